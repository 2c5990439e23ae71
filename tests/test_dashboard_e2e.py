"""The dashboard in headless Chromium against a real daemon (the sim in lockstep): start a meal,
press Go, watch the state change and a bite appear in the chart, press E-STOP and see the banner,
work the single-switch scan, and reconnect by itself when the daemon restarts."""

from __future__ import annotations

import shutil
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest
import pytest_asyncio

from api.app import create_app
from api.server import ApiServer
from feedd.config import Config, load_config, parse_config
from feedd.daemon import Daemon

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


def live_config(data_dir: Path, port: int) -> Config:
    data = load_config(environ={}).model_dump(mode="json")
    data["driver"]["realtime"] = False
    # The scoop replayed at full speed and a lenient spoon check: a bite in seconds, not minutes.
    data["meal"].update(spoon_threshold=0.99, scoop_speed_factor=1.0, speed_far_mps=0.25, speed_near_mps=0.15)
    data["store"]["data_dir"] = str(data_dir)
    data["api"] = {**data["api"], "host": "127.0.0.1", "port": port}
    # Playwright's client runs in this test's event loop, beside the daemon: its own work (launching
    # the browser, decoding screenshots) stalls the loop past 0.1 s, which a real browser never does.
    data["control"]["watchdog_s"] = 0.5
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
