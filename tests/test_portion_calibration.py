"""Portion control's stored calibrations and the bite size: a curve that falls is refused with the
reason, and a target outside what the spoon holds is refused with the spoon's range (config, CLI)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bench.fit_portion import Trial, fit_report
from feedd.cli import main
from feedd.config import load_config
from feedd.errors import BadInput, ConfigError
from feedd.vision.portion import fit_monotone
from feedd.vision.portion.control import PortionMode
from feedd.vision.portion.stored import calibration_path, load_food_portion, parse_food_portion


def _document(**changes: object) -> dict[str, object]:
    document: dict[str, object] = {
        "food": "rice",
        "camera": [160, 120],
        "speed_mps": 0.015,
        "capacity_grams": 6.0,
        "f2d": {"x": [0.0, 600.0, 1300.0], "grams": [0.0, 1.0, 6.0]},
        "f3d": {"x": [0.0, 1.0, 3.0], "grams": [0.0, 2.0, 6.0]},
    }
    document.update(changes)
    return document


def test_a_calibration_whose_grams_fall_is_refused_with_the_reason() -> None:
    # Trials: more area at the stop but fewer grams, well beyond the noise of each threshold.
    area = [400.0] * 4 + [800.0] * 4 + [1200.0] * 4
    grams = [2.0, 2.1, 1.9, 2.0, 4.0, 4.1, 3.9, 4.0, 1.0, 1.1, 0.9, 1.0]
    with pytest.raises(BadInput) as refused:
        fit_monotone(area, grams, unit="px")
    assert refused.value.code == "calibration_not_monotone"
    assert "4.00 g at 800 px but 1.00 g at 1200 px" in refused.value.message
    # A stored file edited into a falling curve is refused on loading, naming the file and the key.
    with pytest.raises(ConfigError, match=r"portion_rice.json: f2d: .*rise strictly"):
        parse_food_portion(
            _document(f2d={"x": [0.0, 600.0, 1300.0], "grams": [0.0, 4.0, 3.0]}), "portion_rice.json"
        )


def test_the_fit_command_refuses_a_falling_curve_and_keeps_a_rising_one(
    capsys: pytest.CaptureFixture[str],
) -> None:
    def trial(i: int, area: float, volume: float, grams: float) -> Trial:
        return Trial(
            seed=1,
            index=i,
            trigger="2d",
            threshold=area,
            stopped=True,
            area_px=area,
            volume_cm3=volume,
            grams=grams,
            stop_s=5.0,
        )

    # Area rises with the grams; the volume falls with them (as a buried spoon's in-pile volume can).
    rows = [(600.0 + 50 * i, 8.0 - 0.4 * i, 0.3 * i) for i in range(16)]
    report = fit_report([trial(i, a, v, g) for i, (a, v, g) in enumerate(rows)])
    assert report["f2d"] is not None and report["f3d"] is None
    assert "f3d: refused: grams fall as cm3 rises" in capsys.readouterr().out


def test_the_shipped_calibration_loads_and_rises() -> None:
    stored = load_food_portion("rice")
    assert stored is not None, f"{calibration_path('rice')} is shipped"
    curve = stored.area_grams
    assert all(b > a for a, b in zip(curve.knots_grams, curve.knots_grams[1:], strict=False))
    assert stored.spoon_range(PortionMode.AREA_2D).max_grams > 0.0


def _too_big() -> float:
    stored = load_food_portion("rice")
    assert stored is not None
    return round(stored.spoon_range(PortionMode.AREA_2D).max_grams + 5.0, 1)


def test_a_bite_size_the_spoon_cannot_hold_is_refused_by_the_config_with_its_range() -> None:
    with pytest.raises(ConfigError) as refused:
        load_config(environ={}, overrides={"meal": {"portion": "2d", "bite_grams": _too_big()}})
    assert "meal.bite_grams" in refused.value.message
    assert (
        "outside what this spoon holds of rice" in refused.value.message and "up to" in refused.value.message
    )
    # Off, the bite size is not a target: the same value is kept for when it is switched on.
    assert (
        load_config(environ={}, overrides={"meal": {"bite_grams": _too_big()}}).meal.bite_grams == _too_big()
    )


def test_feedd_demo_refuses_the_bite_size_before_starting_the_sim(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(
        [
            "demo",
            "--bites",
            "1",
            "--food",
            "rice",
            "--portion",
            "2d",
            "--bite-grams",
            str(_too_big()),
            "--seed",
            "913",
            "--json",
            "--data-dir",
            str(tmp_path),
        ]
    )
    assert code == 2
    err = capsys.readouterr().err
    assert "meal.bite_grams" in err and "up to" in err
    assert not any(tmp_path.iterdir()), "nothing ran: no meal log was made"


def test_a_missing_calibration_is_said_when_portion_control_is_asked_for(tmp_path: Path) -> None:
    assert load_food_portion("rice", tmp_path) is None
    (tmp_path / "portion_rice.json").write_text(json.dumps(_document(capacity_grams=-1)))
    with pytest.raises(ConfigError, match="capacity_grams must be a positive number"):
        load_food_portion("rice", tmp_path)
