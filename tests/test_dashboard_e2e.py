"""The dashboard in headless Chromium against a real daemon (the sim in lockstep): start a meal,
press Go, watch the state change and a bite appear in the chart, press E-STOP and see the banner,
work the single-switch scan, and reconnect by itself when the daemon restarts."""

from __future__ import annotations

import asyncio
import shutil
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest
import pytest_asyncio

from api.app import create_app
from api.server import ApiServer
from feedd.commands import Command, CommandKind, CommandResult, CommandSource
from feedd.config import Config, load_config, parse_config
from feedd.daemon import Daemon
from feedd.events import EventKind
from feedd.flows import State

playwright_api = pytest.importorskip("playwright.async_api")

CHROMIUM = "/usr/bin/chromium"
pytestmark = [
    pytest.mark.sim,
    pytest.mark.asyncio(loop_scope="module"),
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian's chromium is not installed"),
]

CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
WAIT_MS = 600_000  # a safety net for a stuck run, not a timing assertion
SHOT_FOR_THE_LEAD = Path("/tmp/feedd-dashboard.png")
JOBS_SHOT = Path("/tmp/feedd-dashboard-jobs.png")


def live_config(data_dir: Path, port: int) -> Config:
    data = load_config(environ={}).model_dump(mode="json")
    data["driver"]["realtime"] = False
    # The scoop replayed at full speed and a lenient spoon check: a bite in seconds, not minutes.
    data["meal"].update(spoon_threshold=0.99, scoop_speed_factor=1.0, speed_far_mps=0.25, speed_near_mps=0.15)
    data["store"]["data_dir"] = str(data_dir)
    data["api"] = {**data["api"], "host": "127.0.0.1", "port": port}
    # Playwright's client runs in this test's event loop, beside the daemon: its own work (launching
    # the browser, decoding screenshots) stalls the loop, which a real browser never does. At 0.5 s the
    # watchdog still tripped while idle in a fresh-clone CI run (0.506 s, before the first click); the
    # watchdog has tests of its own (tests/test_safety_watchdog.py); this file tests the dashboard.
    data["control"]["watchdog_s"] = 1.0  # the most the config allows
    return parse_config(data, origin="test")


class Stack:
    """A real daemon and its API on one port, restartable on the same port and data."""

    def __init__(self, data_dir: Path) -> None:
        self.data_dir = data_dir
        self.port = 0
        self.daemon: Daemon | None = None
        self.server: ApiServer | None = None

    async def start(self) -> None:
        self.daemon = Daemon(live_config(self.data_dir, self.port), data_dir=self.data_dir)
        await self.daemon.start()
        self.server = ApiServer(create_app(self.daemon), "127.0.0.1", self.port)
        await self.server.start()
        self.port = self.server.port

    async def stop(self) -> None:
        if self.server is not None:
            await self.server.stop()
        if self.daemon is not None:
            await self.daemon.stop()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/"


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def stack(tmp_path_factory: pytest.TempPathFactory) -> AsyncIterator[Stack]:
    running = Stack(tmp_path_factory.mktemp("dashboard-data"))
    await running.start()
    try:
        yield running
    finally:
        await running.stop()


@pytest_asyncio.fixture(scope="module", loop_scope="module")
async def page(stack: Stack) -> AsyncIterator[Any]:
    async with playwright_api.async_playwright() as p:
        browser = await p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        # bypass_csp: Playwright's own waits evaluate strings, which the page's policy (rightly) forbids
        context = await browser.new_context(viewport={"width": 1400, "height": 1000}, bypass_csp=True)
        tab = await context.new_page()
        tab.set_default_timeout(WAIT_MS)
        # The page must fire load (the camera streams wait for it): a minute, well inside the test's timeout.
        tab.set_default_navigation_timeout(60_000)
        errors: list[str] = []
        tab.on("pageerror", lambda err: errors.append(str(err)))
        await tab.goto(stack.url)
        await tab.wait_for_selector("#connection.up")
        yield tab
        assert not errors, errors
        await browser.close()


async def state_of(page: Any) -> str:
    return str(await page.get_attribute("#state-words", "data-state"))


async def test_start_a_meal_go_see_a_bite_then_estop(page: Any, stack: Stack, tmp_path: Path) -> None:
    assert await page.text_content("#waiting-for") == "Start a meal"
    await page.click("#btn-start")
    await page.wait_for_function("document.getElementById('meal-line').textContent.startsWith('Meal of')")
    await page.wait_for_function(
        "document.getElementById('waiting-for').textContent === 'Go for the next bite'"
    )

    await page.focus("#btn-go")  # the keyboard way: focus, then Enter
    await page.keyboard.press("Enter")
    await page.wait_for_function("document.getElementById('state-words').dataset.state !== 'idle'")
    assert await state_of(page) in {"acquiring", "verifying", "to_standoff"}
    assert await page.is_disabled("#settings-apply")  # settings are locked while the arm moves
    await page.screenshot(path=str(tmp_path / "1-moving.png"), full_page=True)

    await page.wait_for_selector("#bite-chart rect.bite-bar")
    await page.wait_for_function("document.getElementById('state-words').dataset.state === 'idle'")
    assert "of 1 bites" in await page.text_content("#bite-summary")
    await page.wait_for_selector("#history-body tr")
    await page.wait_for_selector("#settings-apply:not([disabled])")  # unlocked once the arm rests

    await page.keyboard.press("Escape")  # E-STOP from anywhere
    await page.wait_for_selector("#banner:not([hidden])")
    assert "EMERGENCY STOP" in await page.text_content("#banner-title")
    assert await state_of(page) == "estopped"
    shot = tmp_path / "2-estop.png"
    await page.screenshot(path=str(shot), full_page=True)
    shutil.copyfile(shot, SHOT_FOR_THE_LEAD)


async def test_single_switch_scan_presses_the_lit_button(page: Any) -> None:
    await page.check("#scan-on")
    await page.wait_for_selector("#btn-go.scan-lit")
    assert await page.evaluate("document.activeElement.id") == "btn-go"
    await page.keyboard.press(" ")  # the switch: Go while e-stopped is refused, with the reason
    await page.wait_for_function("document.getElementById('message').textContent.includes('not taken')")
    assert "reset" in (await page.text_content("#message")).lower()
    await page.uncheck("#scan-on")
    await page.click("#banner-reset")
    await page.wait_for_selector("#banner", state="hidden")
    assert await state_of(page) == "idle"


async def test_reconnects_by_itself_when_the_daemon_restarts(page: Any, stack: Stack) -> None:
    await stack.stop()
    await page.wait_for_selector("#connection.down")
    assert "No contact" in await page.text_content("#banner-title")
    await stack.start()  # a new daemon on the same port and data
    await page.wait_for_selector("#connection.up")
    await page.wait_for_selector("#banner", state="hidden")
    await page.wait_for_function("document.getElementById('waiting-for').textContent === 'Start a meal'")
    assert await page.locator("#history-body tr").count() >= 1  # the log survived the restart


# ------------------------------------------------------------------ other jobs, against the API's fake


async def test_drink_give_and_the_object_table_render_and_send(tmp_path: Path) -> None:
    """The flows' part of the status drawn from the status alone (the fake daemon of test_api_unit
    says a drink and then a give are under way): the buttons, the tilt, the sips, the object boxes on
    the workspace image, a tap that sends give with the object's id, and the meal log's sips and
    hand-overs with their source command."""
    from tests.test_api_unit import FakeCamera, FakeDaemon, make_config

    daemon = FakeDaemon(make_config(tmp_path), tmp_path)
    workspace = FakeCamera("workspace", 320, 240)
    workspace.produce(1.0)
    daemon.driver.cameras = {**daemon.driver.cameras, "workspace": workspace}
    health = {"arm": "ok", "cameras": {"scene": "ok", "spoon": "ok", "workspace": "ok"}, "loop": {}}
    controller = daemon.controller
    controller.flow_status = {
        "flow": "drink",
        "health": health,
        "drink": {
            "sub_task": "4 tilt",
            "tilt_deg": 20.0,
            "tilt_max_deg": 45.0,
            "can_tilt_back": True,
            "sips": [{"ml": 12.0, "spilled_ml": 0.5}],
            "cup": {"ml_left": 138.0},
        },
    }
    sent: list[Command] = []  # what reached the daemon (the log keeps one refusal a second)
    submit = daemon.submit

    async def recording(command: Command) -> CommandResult:
        sent.append(command)
        return await submit(command)

    daemon.submit = recording  # type: ignore[method-assign]
    server = ApiServer(create_app(daemon), "127.0.0.1", 0)
    await server.start()
    try:
        async with playwright_api.async_playwright() as p:
            browser = await p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            context = await browser.new_context(viewport={"width": 1400, "height": 1000}, bypass_csp=True)
            tab = await context.new_page()
            tab.set_default_timeout(60_000)
            errors: list[str] = []
            tab.on("pageerror", lambda err: errors.append(str(err)))
            await tab.goto(f"http://127.0.0.1:{server.port}/")
            await tab.wait_for_selector("#connection.up")

            for button in ("#btn-start", "#btn-drink", "#btn-give", "#btn-calibrate", "#give-text"):
                assert await tab.is_visible(button), button
            assert await tab.is_hidden("#btn-open")  # nothing to release while drinking
            await tab.wait_for_selector("#drink-box:not([hidden])")
            assert await tab.text_content("#drink-tilt-words") == "20° of 45°"
            assert await tab.text_content("#drink-step") == "Step 4: tilt"
            assert await tab.is_visible("#btn-less")  # tilted: a step back is offered beside Go
            assert "12.0 ml" in await tab.text_content("#drink-sips")
            assert "0.5 ml spilled" in await tab.text_content("#drink-sips")
            assert await tab.is_hidden("#give-box")
            # Moving away with a residual tilt: "less" would be refused, so it is not offered.
            moving_away = {"sub_task": "6 move away", "tilt_deg": 3.0, "can_tilt_back": False}
            controller.flow_status = {
                **controller.flow_status,
                "drink": {**controller.flow_status["drink"], **moving_away},
            }
            controller.set_state(State.IDLE, "test")  # a state event: the page asks for the status
            await tab.wait_for_selector("#btn-less", state="hidden")
            # A fault with the cup still in the hand: the drink has not ended, so no "last drink".
            stopped = {"sub_task": None, "under_way": True, "holding_cup": True, "can_tilt_back": False}
            controller.flow_status = {
                **controller.flow_status,
                "drink": {**controller.flow_status["drink"], **stopped},
            }
            controller.set_state(State.FAULT, "test")
            await tab.wait_for_function(
                "document.getElementById('drink-step').textContent === 'Stopped with the cup in the hand'"
            )
            assert await tab.is_visible("#drink-box")

            # The give flow now: waiting for "open", with two objects on the table.
            controller.flow_status = {
                "flow": "give",
                "health": health,
                "give": {"object": "red jar", "stage": "waiting_for_open", "handed_over": None},
                "objects": [
                    {"id": 2, "name": "red jar", "side": "left", "bbox_px": [40, 60, 50, 60]},
                    {"id": 3, "name": "bottle", "side": "right", "bbox_px": [200, 50, 40, 90]},
                ],
            }
            controller.set_state(State.IDLE, "test")  # a state event: the page asks for the status
            await tab.wait_for_selector("#btn-open:not([hidden])")
            assert await tab.is_hidden("#drink-box")
            assert "red jar" in await tab.text_content("#give-step")
            await tab.wait_for_function(
                "document.querySelectorAll('#objects-overlay rect.object-box').length === 2"
            )
            assert "bottle (right)" in await tab.text_content("#objects-line")
            assert (await tab.text_content("#objects-line")).startswith("Table: ")  # no age: a fresh picture
            await tab.click("#objects-overlay rect[data-object='3']")
            await tab.wait_for_function(
                "document.getElementById('jobs-message').textContent.startsWith('Give')"
            )
            assert "was not taken" in await tab.text_content("#jobs-message")  # the fake has no give flow

            await tab.fill("#give-text", "the red jar on the left")
            await tab.press("#give-text", "Enter")
            await tab.click("#btn-calibrate")
            await tab.wait_for_function(
                "document.getElementById('jobs-message').textContent.startsWith('Calibrate camera: ')"
            )
            assert "not available" in await tab.text_content("#jobs-message")

            # The camera stopped looking 42 s ago: the caption says the picture is old.
            controller.flow_status = {
                **controller.flow_status,
                "objects": [{**o, "age_s": 42.0} for o in controller.flow_status["objects"]],
            }
            controller.set_state(State.IDLE, "test")
            await tab.wait_for_function(
                "document.getElementById('objects-line').textContent.startsWith('Table as seen 42 s ago: ')"
            )
            assert await tab.locator("#objects-overlay.stale").count() == 1

            # An askew grasp let go: the page says why, in words, with the width the fingers closed to.
            daemon.bus.publish(
                EventKind.TOOL, tool="cup_rim", action="let_go_askew", result="empty", width=0.064
            )
            await tab.wait_for_function(
                "document.getElementById('tool-line').textContent.startsWith('Let the cup go: it was held')"
            )
            assert "(64 mm)" in await tab.text_content("#tool-line")

            # A push on the person the arm backed off from: said, with the force (no banner: not latched).
            daemon.bus.publish(
                EventKind.FAULT,
                code="contact_force",
                message="contact force 1.32 N on the person, over the 1 N limit at the mouth: the arm "
                "stops and backs off",
                state="approaching",
                meal_id=None,
            )
            await tab.wait_for_function(
                "document.getElementById('safety-line').textContent"
                ".startsWith('Backed off: contact force 1.32 N')"
            )

            daemon.bus.publish(EventKind.SIP, ml=12.0, spilled_ml=0.5, source="switch", command_id=4)
            daemon.bus.publish(
                EventKind.HANDOVER,
                object="red jar",
                success=True,
                result="handed_over",
                source="speech",
                command_id=5,
            )
            await tab.wait_for_selector("#results-body tr.handover-row")
            await tab.wait_for_selector("#results-body tr.sip-row")
            row = await tab.text_content("#results-body tr.handover-row")
            assert "red jar" in row and "handed over" in row and "speech (command 5)" in row
            assert "12.0 ml" in await tab.text_content("#results-body tr.sip-row")
            await tab.screenshot(path=str(JOBS_SHOT), full_page=True)

            # A fault mid-drink: the banner gives the reason as a sentence, then what to do.
            controller.flow_status = {**controller.flow_status, "fault": "away_from_face: stalled"}
            controller.set_state(State.FAULT, "test")
            await tab.wait_for_function(  # the state event shows the banner, the status then its reason
                "document.getElementById('banner-text').textContent.startsWith('away_from_face: stalled. ')"
            )
            assert not errors, errors
            await browser.close()
    finally:
        await server.stop()
        daemon.store.close()

    gives = [c.args for c in sent if c.kind is CommandKind.GIVE]
    assert {"object_id": 3} in gives and {"description": "the red jar on the left"} in gives


async def test_bite_chart_says_which_bowl_each_bite_came_from(tmp_path: Path) -> None:
    """A meal with two bowls against the API's fake: the bites already in the log (read from GET
    /meals/{id} on load) and a bite that arrives live (its BITE event) each show their food under the
    bar and their bowl in its tooltip, and the summary counts the bites per bowl."""
    from tests.test_api_unit import FakeDaemon, make_config

    daemon = FakeDaemon(make_config(tmp_path), tmp_path)
    controller = daemon.controller
    await controller.submit(Command(CommandKind.START_MEAL, CommandSource.HTTP))
    controller.finish_bite(grams=4.0, rescoops=0, bowl=("rice", "feeding bowl"))
    controller.finish_bite(grams=3.0, rescoops=1, bowl=("peas", "bowl of peas"))
    await asyncio.to_thread(daemon.store.flush)
    server = ApiServer(create_app(daemon), "127.0.0.1", 0)
    await server.start()
    try:
        async with playwright_api.async_playwright() as p:
            browser = await p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            context = await browser.new_context(viewport={"width": 1400, "height": 1000}, bypass_csp=True)
            tab = await context.new_page()
            tab.set_default_timeout(60_000)
            errors: list[str] = []
            tab.on("pageerror", lambda err: errors.append(str(err)))
            await tab.goto(f"http://127.0.0.1:{server.port}/")
            await tab.wait_for_selector("#connection.up")
            foods = "Array.from(document.querySelectorAll('#bite-chart text.bite-food'), t => t.textContent)"
            await tab.wait_for_function(f"{foods}.length === 2")
            assert await tab.evaluate(foods) == ["rice", "peas"]
            peas = tab.locator("#bite-chart rect.bite-bar[data-bowl='bowl of peas'] title")
            assert "Bite 2 from the bowl of peas (peas): 3.0 g" in await peas.text_content()
            assert "feeding bowl: 1, bowl of peas: 1" in await tab.text_content("#bite-summary")

            controller.finish_bite(grams=5.0, rescoops=0, bowl=("peas", "bowl of peas"))  # live
            await tab.wait_for_function(f"{foods}.length === 3")
            assert await tab.evaluate(foods) == ["rice", "peas", "peas"]
            assert "feeding bowl: 1, bowl of peas: 2" in await tab.text_content("#bite-summary")
            assert not errors, errors
            await browser.close()
    finally:
        await server.stop()
        daemon.store.close()
