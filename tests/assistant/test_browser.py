"""A real browser (Debian's chromium, driven by Playwright) plays one episode by clicks against a real server.

Chromium must be installed (``apt-get install chromium``; ``.ci/run`` does it): without it this test fails, it
is never skipped. ``BLRHAC_SCREENSHOT=docs/assistant.png`` also writes the README's screenshot there.
"""

import os
import re
import shutil
from pathlib import Path

import pytest
from playwright.sync_api import expect, sync_playwright
from server_process import Server

CHROMIUM = os.environ.get("BLRHAC_CHROMIUM", "/usr/bin/chromium")
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--no-first-run"]


@pytest.fixture()
def page(tmp_path, kitchen_checkpoint):
    if not Path(CHROMIUM).is_file():
        pytest.fail(f"{CHROMIUM} is missing: install it with `apt-get install chromium` or set BLRHAC_CHROMIUM (README)")
    server = Server(f"checkpoint={kitchen_checkpoint}", f"db={tmp_path / 'sessions.sqlite'}", "env=kitchen")
    try:
        with sync_playwright() as playwright:
            context = playwright.chromium.launch_persistent_context(
                str(tmp_path / "profile"), executable_path=CHROMIUM, args=ARGS, headless=True,
                viewport={"width": 1100, "height": 760},
            )
            page = context.new_page()
            errors = []
            page.on("pageerror", lambda err: errors.append(str(err)))
            page.on("console", lambda msg: errors.append(msg.text) if msg.type == "error" else None)
            page.goto(server.url + "/")
            yield page, server
            context.close()
            assert not errors, errors
    finally:
        server.kill()


def placed(page) -> int:
    return page.locator(".cell.occupied").count()


def test_a_person_plays_an_episode_by_clicks(page, tmp_path):
    page, server = page
    rack = page.locator("#rack button.object")
    expect(rack).to_have_count(8)
    expect(page.locator(".cell")).to_have_count(8)
    expect(page.locator(".cell .name").first).to_have_text("top left")  # the kitchen's real names
    accepted = 0
    for t in range(8):
        choice = page.locator("#rack button.object:not([disabled])").first
        name = choice.inner_text()
        choice.click()
        proposed = page.locator(".cell.proposed")
        expect(proposed).to_have_count(1)
        expect(page.locator("#accept")).to_be_enabled()
        expect(page.locator("#surface-hint")).to_contain_text("Suggested:")
        alternatives = page.locator(".cell.vacant.choosable:not(.proposed)")
        if t % 3 == 1 and alternatives.count():
            target = alternatives.first
            where = target.get_attribute("data-location")
            target.click()
        else:
            where = proposed.get_attribute("data-location")
            page.locator("#accept").click()
            accepted += 1
        cell = page.locator(f'.cell[data-location="{where}"]')
        expect(cell).to_have_class(re.compile(r"\boccupied\b"))
        expect(cell.locator(".item")).to_have_text(name)
        assert placed(page) == t + 1
    expect(page.locator("#rack button.object")).to_have_count(0)
    expect(page.locator("#summary")).to_be_visible()
    expect(page.locator("#summary-title")).to_have_text("Episode 1 finished")
    expect(page.locator("#summary-text")).to_contain_text(f"{round(100 * accepted / 8)}% of the objects")
    expect(page.locator("#chart circle")).to_have_count(1)
    expect(page.locator(".cell.corrected")).to_have_count(8 - accepted)
    page.locator("#next").click()
    expect(page.locator("#rack button.object")).to_have_count(8)
    expect(page.locator(".cell.occupied")).to_have_count(0)
    expect(page.locator("#episode-label")).to_contain_text("Episode 2")
    page.reload()  # the token lives in localStorage: the person carries on in the same session
    expect(page.locator("#episode-label")).to_contain_text("Episode 2")
    expect(page.locator("#chart circle")).to_have_count(1)
    for t in range(5):  # part of episode 2, then a proposal on screen: the README's screenshot
        page.locator("#rack button.object:not([disabled])").first.click()
        expect(page.locator(".cell.proposed")).to_have_count(1)
        page.locator("#accept").click()
        expect(page.locator(".cell.occupied")).to_have_count(t + 1)
    page.locator("#rack button.object:not([disabled])").first.click()
    expect(page.locator(".cell.proposed .item")).to_contain_text("suggested for the")
    snapshot = tmp_path / "assistant.png"
    page.screenshot(path=str(snapshot), full_page=True)
    assert snapshot.stat().st_size > 10_000
    if os.environ.get("BLRHAC_SCREENSHOT"):
        shutil.copyfile(snapshot, os.environ["BLRHAC_SCREENSHOT"])
