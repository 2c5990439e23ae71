"""Transcript → command: the phrases of every flow, object descriptions and their resolution."""

from __future__ import annotations

import pytest

from feedd.commands import Command, CommandKind, CommandSource
from feedd.inputs.intents import NotUnderstood, interpret, parse_transcript
from feedd.inputs.object_reference import ObjectDescription, describe
from feedd.inputs.scene import SceneObject, lateral_offsets, person_right, scene_from
from feedd.inputs.speech_samples import SAMPLE_SCENE

ACROSS = [-1.0, 0.0, 0.0]  # the person faces the robot base: their right is +y
BESIDE = [1.0, 0.0, 0.0]  # the person sits beside the robot looking the same way: their right is -y
SCENE = scene_from(SAMPLE_SCENE)


def command(
    text: str, scene: list[SceneObject] = SCENE, facing: list[float] = ACROSS
) -> Command | NotUnderstood:
    return interpret(text, scene, person_facing=facing, min_lateral_separation_m=0.03)


@pytest.mark.parametrize(
    ("text", "kind"),
    [
        ("go", CommandKind.GO),
        ("Next!", CommandKind.GO),
        ("robot, go ahead please", CommandKind.GO),
        ("stop", CommandKind.CANCEL),
        ("Cancel that.", CommandKind.CANCEL),
        ("emergency stop", CommandKind.ESTOP),
        ("pause", CommandKind.PAUSE),
        ("hold on", CommandKind.PAUSE),
        ("resume", CommandKind.RESUME),
        ("please continue", CommandKind.RESUME),
        ("skip this one", CommandKind.SKIP),
        ("scoop again", CommandKind.RESCOOP),
        ("re-scoop", CommandKind.RESCOOP),
        ("more", CommandKind.MORE),
        ("bigger bites please", CommandKind.MORE),
        ("less", CommandKind.LESS),
        ("a smaller bite", CommandKind.LESS),
        ("open", CommandKind.OPEN),
        ("open the gripper", CommandKind.OPEN),
        ("let go", CommandKind.OPEN),
        ("I'm thirsty", CommandKind.DRINK),
        ("give me a drink", CommandKind.DRINK),
        ("I would like a drink, thank you", CommandKind.DRINK),
        ("feed me", CommandKind.FEED),
        ("another bite", CommandKind.FEED),
    ],
)
def test_every_flow_has_its_phrases(text: str, kind: CommandKind) -> None:
    result = command(text)
    assert isinstance(result, Command), result
    assert result.kind is kind
    assert result.source is CommandSource.SPEECH
    assert "object" not in result.args and "food" not in result.args


def test_the_object_description_is_extracted_as_the_speech_paper_does() -> None:
    intent = parse_transcript("Please give me the medicine jar on the left.")
    assert not isinstance(intent, NotUnderstood)
    assert intent.kind is CommandKind.GIVE
    assert intent.description == ObjectDescription(
        text="the medicine jar on the left", nouns=("medicine", "jar"), colour=None, side="left"
    )
    with_cover = describe(["medicine", "jar", "with", "blue", "cover"])
    assert with_cover == ObjectDescription("medicine jar with blue cover", ("medicine", "jar"), "blue", None)
    assert describe(["the", "thermometer", "on", "the", "table"]) == ObjectDescription(
        "the thermometer on the table", ("thermometer",), None, None
    )


@pytest.mark.parametrize(
    ("text", "kind", "name", "colour"),
    [
        ("please give me the medicine jar on the left", CommandKind.GIVE, "medicine jar", "red"),
        ("give me the jar on the right", CommandKind.GIVE, "medicine jar", "blue"),
        ("I want the medicine jar with blue cover", CommandKind.GIVE, "medicine jar", "blue"),
        ("bring me the red medicine jar", CommandKind.GIVE, "medicine jar", "red"),
        ("hand me the green one", CommandKind.GIVE, "bottle", "green"),
        ("pass me the cup", CommandKind.GIVE, "cup", "white"),
        ("get me the one on my right", CommandKind.GIVE, "cup", "white"),
        ("give me the left jar", CommandKind.GIVE, "medicine jar", "red"),
        ("feed me the bread", CommandKind.FEED, "bread", "brown"),
        ("feed me with some bread", CommandKind.FEED, "bread", "brown"),
        ("I want to eat the apple", CommandKind.FEED, "apple", "red"),
        ("I need the bottle", CommandKind.GIVE, "bottle", "green"),
        ("drink from the white cup", CommandKind.DRINK, "cup", "white"),
    ],
)
def test_descriptions_resolve_to_the_scene_object(
    text: str, kind: CommandKind, name: str, colour: str
) -> None:
    result = command(text)
    assert isinstance(result, Command), result
    assert result.kind is kind
    key = "food" if kind is CommandKind.FEED else "object"
    assert (result.args[key], result.args["colour"]) == (name, colour)
    target = next(o for o in SCENE if (o.name, o.colour) == (name, colour))
    assert result.args["position"] == list(target.position)
    assert result.args["transcript"]


def test_left_and_right_are_the_persons_own() -> None:
    assert person_right(ACROSS) == pytest.approx([0.0, 1.0, 0.0])
    assert person_right(BESIDE) == pytest.approx([0.0, -1.0, 0.0])
    across = command("give me the medicine jar on the left", facing=ACROSS)
    beside = command("give me the medicine jar on the left", facing=BESIDE)
    assert isinstance(across, Command) and isinstance(beside, Command)
    assert across.args["colour"] == "red"  # at y = -0.2: the left of a person looking along -x
    assert beside.args["colour"] == "blue"  # at y = +0.2: the left of a person looking along +x
    offsets = lateral_offsets(SCENE, ACROSS)
    assert offsets[0] < 0 < offsets[1]


@pytest.mark.parametrize(
    ("text", "code", "says"),
    [
        ("give me the medicine jar", "object_unclear", "two medicine jars: left or right?"),
        ("give me the red one", "object_unclear", "two red objects"),
        ("give me the purple bottle", "object_unclear", "no purple bottle in view; I see: a red jar"),
        ("give me the thermometer", "object_unclear", "no thermometer in view"),
        ("give me the cup on the left", "object_unclear", "on your right, not your left"),
        ("give me", "not_understood", "what?"),
        ("give me the one", "object_unclear", "which object"),
        ("give me the red jar on the left and right", "not_understood", "both left and right"),
        ("give me the red and blue jar", "not_understood", "more than one colour"),
        ("give me the jar with a straw", "not_understood", "with a straw"),
        ("feed me the soup", "object_unclear", "no soup in view"),
    ],
)
def test_unclear_objects_are_refused_with_why(text: str, code: str, says: str) -> None:
    result = command(text)
    assert isinstance(result, NotUnderstood)
    assert result.code == code
    assert says in result.reason


def test_objects_too_close_to_tell_apart_by_side_are_refused() -> None:
    close = [
        SceneObject("jar", "red", (0.5, 0.00, 0.0)),
        SceneObject("jar", "blue", (0.5, 0.02, 0.0)),
        SceneObject("cup", "white", (0.5, 0.30, 0.0)),
    ]
    result = command("give me the jar on the left", close)
    assert isinstance(result, NotUnderstood) and "cannot tell" in result.reason
    assert isinstance(command("give me the jar on the left", close[:1] + close[2:]), Command)


@pytest.mark.parametrize(
    ("text", "unknown"),
    [
        ("go to hell", ("to", "hell")),
        ("do not go", ("not",)),
        ("I am not ready", ("not",)),
        ("no more food", ("no",)),
        ("hello there", ("hello", "there")),
        ("what a lovely day", ("what", "a", "lovely", "day")),
    ],
)
def test_unknown_transcripts_are_refused_with_what_was_not_understood(
    text: str, unknown: tuple[str, ...]
) -> None:
    result = command(text)
    assert isinstance(result, NotUnderstood)
    assert result.unknown == unknown


def test_empty_transcripts_are_refused() -> None:
    for text in ("", "   ", "please", "..."):
        assert isinstance(command(text), NotUnderstood)


def test_scene_objects_come_from_plain_mappings_and_bad_ones_are_refused() -> None:
    from feedd.errors import BadInput

    assert SceneObject.from_mapping({"name": " Medicine Jar ", "colour": "Red", "position": [1, 2, 3]}) == (
        SceneObject("medicine jar", "red", (1.0, 2.0, 3.0))
    )
    with pytest.raises(BadInput):
        SceneObject.from_mapping({"name": "jar", "position": [1, 2]})
    with pytest.raises(BadInput):
        SceneObject.from_mapping({"colour": "red", "position": [1, 2, 3]})
