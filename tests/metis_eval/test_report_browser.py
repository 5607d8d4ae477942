"""The browsable reports, opened from file:// in a real headless Chromium (Debian's chromium and
chromedriver, driven by selenium): report.html, a scene page, leaderboard.html and compare.html.

Chromium is required, not optional: `.ci/run` installs it. Without it the browser tests fail
with the apt command that installs it.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from metis_eval.cli.main import app

INSTALL = "apt-get install -y --no-install-recommends chromium chromium-driver"
HOSTILE = '</script><script>window.pwned = 1</script><img src=x onerror="window.pwned = 2">'
AGENT = f'''
from agents.base import BaseAgent
from agents.constant_velocity import ConstantVelocityAgent


class Hostile(BaseAgent):
    """Constant velocity, except that it raises a message full of markup on lane_change scenes after 1 s."""

    name = "hostile"

    def __init__(self) -> None:
        self._cv = ConstantVelocityAgent()

    def act(self, observation):
        if "lane_change" in observation.scene_id and observation.time_s >= 1.0:
            raise RuntimeError({HOSTILE!r})
        return self._cv.act(observation)
'''
BOARD = """
name = "browser <test> & board"
suites = ["mini"]
modes = ["closed-loop"]
num_scenes = 1
[execution]
workers = 1
batch_size = 1
[[entries]]
name = "CV"
agent = "constant_velocity"
[[entries]]
name = "Human <b>"
agent = "human"
"""


def _cli(*args: str) -> str:
    result = CliRunner().invoke(app, list(args))
    assert result.exit_code == 0, result.output
    return result.output


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> dict[str, Path]:
    """A run directory holding a closed-loop run (2 scenes, one failing) and a pseudo run (2
    scenes), its report; a 2-entry leaderboard of 1 scene."""
    root = tmp_path_factory.mktemp("reports")
    agent = root / "hostile.py"
    agent.write_text(AGENT)
    run = root / "run"
    common = ["--suite", "mini", "--num-scenes", "2", "--batch-size", "2", "--out", str(run)]
    _cli("score", "--agent", f"{agent}:Hostile", "--mode", "closed-loop", *common)
    _cli("score", "--agent", "constant_velocity", "--mode", "pseudo", *common)
    _cli("report", str(run))
    board = root / "board.toml"
    board.write_text(BOARD)
    _cli("leaderboard", str(board), "--out", str(root / "board"))
    return {"run": run, "board": root / "board"}


@pytest.fixture(scope="module")
def browser():
    missing = [name for name in ("chromium", "chromedriver") if shutil.which(name) is None]
    if missing:
        pytest.fail(f"{' and '.join(missing)} not found: the report's browser tests need `{INSTALL}` (.ci/run does it)")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = shutil.which("chromium")
    for flag in (
        "--headless=new",
        "--no-sandbox",  # root in CI
        "--disable-dev-shm-usage",
        "--disable-gpu",
        "--window-size=1440,1000",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-default-apps",
        "--disable-sync",
    ):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=options)
    driver.set_page_load_timeout(30)
    yield driver
    driver.quit()


def _open(driver, path: Path, fragment: str = "") -> None:
    driver.get(path.resolve().as_uri() + fragment)
    _wait(driver, lambda: driver.execute_script("return document.readyState") == "complete")


def _wait(driver, condition, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "timed out waiting for the page"
        time.sleep(0.05)


def _no_console_errors(driver) -> None:
    errors = [e for e in driver.get_log("browser") if e["level"] in ("SEVERE", "ERROR")]
    assert not errors, errors


def _column(driver, table, header: str) -> list[str]:
    headers = [th.text.strip() for th in table.find_elements("css selector", "thead th")]
    index = headers.index(header)
    rows = [r for r in table.find_elements("css selector", "tbody tr:not(.detail)") if r.is_displayed()]
    return [r.find_elements("tag name", "td")[index].get_attribute("data-v") for r in rows]


def _click_header(table, header: str) -> None:
    [th] = [th for th in table.find_elements("css selector", "thead th") if th.text.strip() == header]
    th.click()


def test_run_report_sorts_filters_and_escapes(built, browser):
    _open(browser, built["run"] / "report.html")
    _no_console_errors(browser)
    assert browser.execute_script("return window.pwned === undefined")  # the error's markup stayed text
    assert HOSTILE in browser.find_element("tag name", "body").text
    [closed, pseudo] = browser.find_elements("css selector", "table[id^=scenes-]")
    before = _column(browser, closed, "scene")
    assert len(before) == 2 and before == sorted(before)
    _click_header(closed, "EP")
    progress = [float(v) for v in _column(browser, closed, "EP")]
    assert progress == sorted(progress) and progress[0] < progress[1]  # the failed scene (0) first
    assert _column(browser, closed, "scene") == before[::-1]  # the order really changed
    _click_header(closed, "EP")
    assert [float(v) for v in _column(browser, closed, "EP")] == sorted(progress, reverse=True)
    _click_header(closed, "scene")
    assert _column(browser, closed, "scene") == before
    select = closed.find_element(
        "xpath", "preceding::div[contains(@class,'filters')][1]//select[@data-filter='outcome']"
    )
    select.find_element("css selector", "option[value=agent_error]").click()
    assert len(_column(browser, closed, "scene")) == 1 and "lane_change" in _column(browser, closed, "scene")[0]
    select.find_element("css selector", "option[value='']").click()
    types = pseudo.find_element("xpath", "preceding::div[contains(@class,'filters')][1]//select[@data-filter='type']")
    types.find_element("css selector", "option[value=following]").click()
    assert [v.split("-")[-1] for v in _column(browser, pseudo, "scene")] == ["following"]
    assert "1 of 2 shown" in pseudo.find_element("xpath", "preceding::span[@class='shown'][1]").text
    button = closed.find_element("css selector", "button.toggle")
    button.click()
    detail = closed.find_element("css selector", "tr.detail:not([hidden])")
    assert "stage 1" in detail.text and "EPDMS" in detail.text
    assert browser.find_elements("css selector", "td.heat") and browser.find_elements("css selector", ".colourbar")
    assert "Foxglove or Lichtblick" in browser.find_element("tag name", "body").text
    assert "no at-fault collision" in browser.find_element("css selector", "details.abbr").text
    _no_console_errors(browser)


def _player(driver) -> dict:
    return driver.execute_script("return window.metisPlayer")


def test_scene_page_plays_and_the_slider_moves_the_car(built, browser):
    from selenium.webdriver.common.keys import Keys

    page = built["run"] / "scenes" / "mini-00000-following.closed-loop.html"
    _open(browser, page)
    _no_console_errors(browser)
    canvas = browser.find_element("id", "view")
    start = (float(canvas.get_attribute("data-ego-x")), float(canvas.get_attribute("data-ego-y")))
    assert _player(browser)["tick"] == 0 and _player(browser)["ticks"] > 40
    camera = browser.find_element("id", "camera")
    assert camera.is_displayed() and camera.get_attribute("src").startswith("data:image/jpeg;base64,")
    label = browser.find_element("id", "time").text
    browser.find_element("id", "play").click()
    slider = browser.find_element("id", "slider")
    _wait(browser, lambda: int(slider.get_attribute("value")) >= 3)
    assert browser.find_element("id", "time").text != label and _player(browser)["playing"]
    browser.find_element("id", "play").click()  # pause
    slider.send_keys(Keys.END)  # a real key press on the range input
    end = _player(browser)
    assert end["tick"] == end["ticks"] - 1 and not end["playing"]
    moved = (float(canvas.get_attribute("data-ego-x")), float(canvas.get_attribute("data-ego-y")))
    assert abs(moved[0] - start[0]) + abs(moved[1] - start[1]) > 20  # constant velocity drives on for 8 s
    slider.send_keys(Keys.HOME)
    back = (float(canvas.get_attribute("data-ego-x")), float(canvas.get_attribute("data-ego-y")))
    assert back == start
    steps = browser.find_elements("css selector", "#steps tr[data-plan]")
    assert len(steps) == 16  # two stages of 8 plans
    steps[5].click()
    assert "stage 1" in browser.find_element("id", "tick-info").text
    _no_console_errors(browser)
    _open(browser, built["run"] / "scenes" / "mini-00001-lane_change.closed-loop.html")  # the failed scene
    _no_console_errors(browser)
    assert browser.execute_script("return window.pwned === undefined") and "agent_error" in browser.page_source
    _open(browser, built["run"] / "scenes" / "mini-00001-lane_change.pseudo.html")
    _no_console_errors(browser)
    assert _player(browser)["ticks"] % 9 == 0  # each frame's plan, every 0.5 s over 4 s


def test_leaderboard_sorts_and_compares_two_entries(built, browser):
    board = built["board"]
    _open(browser, board / "leaderboard.html")
    _no_console_errors(browser)
    table = browser.find_element("id", "board-0")
    assert [v for v in _column(browser, table, "entry")] == ["CV", "Human <b>"]
    _click_header(table, "entry")
    _click_header(table, "entry")
    assert _column(browser, table, "entry") == ["Human <b>", "CV"]
    cells = browser.find_elements("css selector", "#types-0 td.heat")
    assert cells and all(c.text.replace(".", "").isdigit() or c.text == "-" for c in cells)
    assert "0 worst, 100 best" in browser.find_element("css selector", ".colourbar").text
    link = browser.find_element("css selector", "#scenes-0 a[href^='compare.html']")
    link.click()
    _wait(browser, lambda: (browser.execute_script("return window.metisCompare") or {}).get("keys", 0) > 40)
    _no_console_errors(browser)
    browser.find_element("id", "play").click()
    _wait(browser, lambda: browser.execute_script("return window.metisCompare.pos") >= 3)
    browser.find_element("id", "play").click()
    pos = browser.execute_script("return window.metisCompare.pos")
    assert pos >= 3
    for side in ("left", "right"):  # both sides show the same scene time (the same tick: same keys)
        browser.switch_to.frame(browser.find_element("id", side))
        _wait(browser, lambda: _player(browser)["tick"] == pos)  # seek messages are asynchronous
        browser.switch_to.default_content()
    _no_console_errors(browser)


def test_pages_are_deterministic_small_and_escaped(built):
    run = built["run"]
    pages = sorted((run / "scenes").glob("*.html"))
    assert len(pages) == 4
    before = {p: p.read_bytes() for p in [run / "report.html", *pages]}
    _cli("report", str(run), "--force")
    assert {p: p.read_bytes() for p in before} == before  # same inputs, same bytes
    for path, data in before.items():
        text = data.decode()
        assert "http://" not in text and "https://" not in text  # nothing fetched from anywhere
        assert "<script>window.pwned" not in text and 'onerror="window' not in text
        assert len(data) < 1_500_000, (path, len(data))
    summary = json.loads((built["board"] / "leaderboard.json").read_text())
    assert len(summary["cells"]) == 2


def test_report_refuses_a_folder_that_is_not_a_run(tmp_path):
    result = CliRunner().invoke(app, ["report", str(tmp_path)])
    assert result.exit_code == 2 and "not a run directory" in result.output


def test_a_damaged_recording_costs_only_its_scene_page(built, tmp_path):
    from metis_eval.report import after_run

    run = tmp_path / "run"
    shutil.copytree(built["run"], run, ignore=shutil.ignore_patterns(".lock"))
    damaged = run / "recordings" / "mini-00000-following.pseudo.mcap"
    damaged.write_bytes(damaged.read_bytes()[:5000])  # cut: no footer, no attachment
    assert after_run(run) == f"report: {run / 'report.html'}"
    text = (run / "report.html").read_text()
    assert "no page" in text and str(damaged.name) in text
    assert (run / "scenes" / "mini-00001-lane_change.pseudo.html").is_file()
    # the stale page of the damaged recording is not linked any more
    assert 'href="scenes/mini-00000-following.pseudo.html"' not in text
