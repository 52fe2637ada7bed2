"""A real browser (Debian's chromium, driven by Playwright) plays one episode by clicks against a real server.

Chromium must be installed (``apt-get install chromium``; ``scripts/test.sh``, the README's test command, does
it): without it this test fails, it is never skipped. ``BLRHAC_SCREENSHOT=docs/assistant.png`` also writes the
docs' screenshot there.
"""

import contextlib
import os
import re
import shutil
import time
from pathlib import Path

import httpx
import pytest
from axe_playwright_python.sync_playwright import Axe
from playwright.sync_api import expect, sync_playwright
from server_process import Server

CHROMIUM = os.environ.get("BLRHAC_CHROMIUM", "/usr/bin/chromium")
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--no-first-run"]


def need_chromium() -> None:
    """The browser tests fail, never skip, without Chromium."""
    if not Path(CHROMIUM).is_file():
        pytest.fail(f"{CHROMIUM} is missing: install it with `apt-get install chromium` or set BLRHAC_CHROMIUM (docs/checks.md)")


@contextlib.contextmanager
def served_page(tmp_path, *server_args):
    """A fresh Chromium profile's page at ``/`` of a real server started with ``server_args``; yields
    (page, server, errors) and fails on any page or console error collected meanwhile."""
    need_chromium()
    server = Server(*server_args)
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
            yield page, server, errors
            context.close()
            assert not errors, errors
    finally:
        server.kill()


@pytest.fixture()
def page(tmp_path, kitchen_checkpoint):
    with served_page(tmp_path, f"checkpoint={kitchen_checkpoint}", f"db={tmp_path / 'sessions.sqlite'}", "env=kitchen") as opened:
        yield opened


def log_in(page, url: str, password: str) -> None:
    """The researcher's page and its password form (the browser keeps a session cookie, never the password)."""
    page.goto(url + "/researcher")
    page.fill("#password", password)
    page.click("#login-form button[type=submit]")
    expect(page.locator("#accuracy")).to_be_visible()


def wait_until(page, predicate: str, timeout: float = 10) -> None:
    """Poll a function of the page (the page's CSP refuses wait_for_function's string predicates)."""
    deadline = time.monotonic() + timeout
    while not page.evaluate(predicate):
        assert time.monotonic() < deadline, predicate
        time.sleep(0.05)


def placed(page) -> int:
    return page.locator(".cell.occupied").count()


@pytest.mark.cost(5)
def test_a_person_plays_an_episode_by_clicks(page, tmp_path):
    page, server, _ = page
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


def serious_violations(page) -> list[str]:
    """axe-core's serious and critical accessibility violations of the page as it stands."""
    results = Axe().run(page).response
    return [f"{v['id']}: {v['help']} at {[n.get('target') for n in v['nodes']][:5]} ({v['nodes'][0].get('failureSummary', '')[:200]})"
            for v in results["violations"] if v.get("impact") in ("serious", "critical")]


def box(page, name):
    return page.locator(".cell", has=page.locator(".name", has_text=re.compile(f"^{name}$"))).bounding_box()


@pytest.mark.cost(8)
def test_the_page_draws_the_kitchen_plays_by_keyboard_fits_a_phone_and_survives_a_blip(page):
    page, server, errors = page
    expect(page.locator("#rack button.object")).to_have_count(8)
    top_left, bottom_left, bottom_right, drawer = (box(page, n) for n in ("top left", "bottom left", "bottom right", "drawer"))
    assert abs(bottom_left["x"] - top_left["x"]) < 2 and bottom_left["y"] > top_left["y"] + top_left["height"]  # left column
    assert bottom_right["x"] > bottom_left["x"] + bottom_left["width"] and drawer["y"] > bottom_left["y"]
    assert serious_violations(page) == []
    for t in range(8):  # the whole episode by keyboard: a digit picks, Enter accepts
        page.keyboard.press("1")
        expect(page.locator(".cell.proposed")).to_have_count(1)
        expect(page.locator("#rack button.selected")).to_have_count(1)  # one chip, even of two identical objects
        if t == 0:
            assert serious_violations(page) == []
        page.keyboard.press("Enter")
        expect(page.locator(".cell.occupied")).to_have_count(t + 1)
    expect(page.locator("#rack-hint")).to_contain_text("Next episode")
    expect(page.locator("#chart text.tick")).to_have_text(["1"])
    expect(page.locator("#chart text.value")).to_have_text([re.compile(r"^\d+%$")])
    assert serious_violations(page) == []

    page.set_viewport_size({"width": 390, "height": 844})
    assert page.evaluate("document.documentElement.scrollWidth") <= 390  # nothing spills sideways
    next_button = page.locator("#next").bounding_box()
    assert next_button["y"] + next_button["height"] <= 844  # no scrolling to find it

    page.route("**/api/**", lambda route: route.abort())  # the network goes away
    page.keyboard.press("Enter")
    expect(page.locator("#status")).to_contain_text("cannot be reached")
    page.unroute("**/api/**")
    expect(page.locator("#status")).to_contain_text("Reconnected", timeout=10_000)
    assert set(errors) <= {"Failed to load resource: net::ERR_FAILED"}  # the aborted requests, nothing else
    errors.clear()
    page.keyboard.press("Enter")  # the click that was lost is made again
    expect(page.locator("#episode-label")).to_contain_text("Episode 2")
    expect(page.locator("#rack button.object")).to_have_count(8)

    page.goto(server.url + "/?participant=P-2")  # the next participant on this browser: a session of their own
    expect(page.locator("#episode-label")).to_contain_text("Episode 1")
    page.goto(server.url + "/")  # the first one's is still theirs
    expect(page.locator("#episode-label")).to_contain_text("Episode 2")


@pytest.mark.cost(7)
def test_the_researcher_sees_participants_withdraws_one_and_starts_the_next(tmp_path, kitchen_checkpoint):
    need_chromium()
    secret = "researcher secret"
    server = Server(f"checkpoint={kitchen_checkpoint}", f"db={tmp_path / 'sessions.sqlite'}", "env=kitchen",
                    env={"BLRHAC_PASSWORD": secret})
    try:
        client = httpx.Client(base_url=server.url)
        for body in ({"participant": "P-7"}, {}):
            assert client.post("/api/sessions", json=body).status_code == 201
        with sync_playwright() as playwright:
            context = playwright.chromium.launch_persistent_context(
                str(tmp_path / "profile"), executable_path=CHROMIUM, args=ARGS, headless=True,
            )
            page = context.new_page()
            log_in(page, server.url, secret)
            rows = page.locator("#sessions tr")
            expect(rows).to_have_count(2)
            expect(page.locator("#sessions")).to_contain_text("P-7")
            wait_until(page, "() => document.getElementById('accuracy').naturalWidth > 300")  # the figure, drawn
            assert serious_violations(page) == []
            page.on("dialog", lambda dialog: dialog.accept())
            rows.filter(has_text="P-7").locator("button.withdraw").click()
            expect(rows).to_have_count(1)
            expect(page.locator("#sessions")).not_to_contain_text("P-7")
            page.fill("#participant-id", "P-8")  # lab mode: the next participant on this browser
            page.click("text=Start their session")
            expect(page).to_have_url(server.url + "/?participant=P-8")
            expect(page.locator("#episode-label")).to_contain_text("Episode 1")
            context.close()
        participants = client.get("/api/researcher/sessions", auth=("researcher", secret)).json()["sessions"]
        assert [s["participant"] for s in participants] == [None, "P-8"]
    finally:
        server.kill()


@pytest.mark.cost(9)
def test_a_participant_goes_through_the_whole_study_and_the_lab_hands_over(tmp_path, kitchen_checkpoint):
    """consent -> instructions -> practice -> two conditions -> questionnaire -> completion code, by keyboard and
    clicks, axe-clean at every stage; then the researcher sees them done and starts the next one here."""
    need_chromium()
    from test_study import study_file

    secret = "researcher secret"
    path = study_file(tmp_path, kitchen_checkpoint, assignment="within", episodes=1, practice_episodes=1)
    server = Server(f"study={path}", f"db={tmp_path / 'study.sqlite'}", env={"BLRHAC_PASSWORD": secret})
    try:
        with sync_playwright() as playwright:
            context = playwright.chromium.launch_persistent_context(
                str(tmp_path / "profile"), executable_path=CHROMIUM, args=ARGS, headless=True,
            )
            page = context.new_page()
            errors = []
            page.on("pageerror", lambda err: errors.append(str(err)))
            page.goto(server.url + "/?participant=P-1")
            expect(page.locator("#stage-title")).to_have_text("Before you start")
            expect(page.locator("#stage-text")).to_contain_text("You agree to take part.")
            expect(page.locator(".play").first).to_be_hidden()
            assert serious_violations(page) == []
            page.click("text=I agree to take part")
            expect(page.locator("#stage-title")).to_have_text("How it works")
            assert serious_violations(page) == []
            page.click("text=Start")
            for label in ("Practice", "Part 1 of 2", "Part 2 of 2"):
                expect(page.locator("#episode-label")).to_contain_text(label)
                expect(page.locator("#episode-label")).to_contain_text("Episode 1 of 1")
                for t in range(8):
                    page.keyboard.press("1")
                    expect(page.locator(".cell.proposed")).to_have_count(1)
                    page.keyboard.press("Enter")
                    expect(page.locator(".cell.occupied")).to_have_count(t + 1)
                expect(page.locator("#next")).to_be_visible()
                if label == "Practice":
                    expect(page.locator("#next")).to_have_text("Go on to the next part")
                    page.reload()  # between parts, a reload carries on where they were
                    expect(page.locator("#episode-label")).to_contain_text("Part 1 of 2")
                    continue
                page.locator("#next").click()
            expect(page.locator("#stage-title")).to_have_text("A few questions")
            assert serious_violations(page) == []
            page.click("#questionnaire button[type=submit]")
            expect(page.locator("#status")).to_contain_text("Please answer")
            page.check('#questionnaire input[name="helpful"][value="4"]')
            page.fill('#questionnaire textarea[name="comments"]', "It learned fast.")
            page.click("#questionnaire button[type=submit]")
            expect(page.locator("#stage-title")).to_have_text("Thank you")
            expect(page.locator("#completion-code")).to_have_text("C0FFEE")
            assert serious_violations(page) == []
            log_in(page, server.url, secret)  # the lab: the researcher's page on the same browser
            expect(page.locator("#participants tr")).to_have_count(1)
            expect(page.locator("#participants")).to_contain_text("P-1")
            expect(page.locator("#participants")).to_contain_text("done")
            expect(page.locator("#participants")).to_contain_text("It learned fast.")
            assert serious_violations(page) == []
            page.fill("#participant-id", "P-2")
            page.click("text=Start their session")
            expect(page.locator("#stage-title")).to_have_text("Before you start")  # P-2's own flow, from the start
            page.goto(server.url + "/?participant=P-1")
            expect(page.locator("#completion-code")).to_have_text("C0FFEE")  # P-1's is still theirs
            assert not errors, errors
            context.close()
        answers = httpx.get(server.url + "/api/researcher/participants", auth=("researcher", secret)).json()["participants"]
        assert [(p["participant"], p["stage"]) for p in answers] == [("P-1", "done"), ("P-2", "consent")]
        assert answers[0]["answers"] == {"helpful": 4, "comments": "It learned fast."}
        assert answers[1]["conditions"] == list(reversed(answers[0]["conditions"]))  # counterbalanced
    finally:
        server.kill()


@pytest.mark.cost(6)
def test_an_assistant_that_asks_shows_a_question_instead_of_a_suggestion(tmp_path, kitchen_checkpoint):
    need_chromium()
    server = Server(f"checkpoint={kitchen_checkpoint}", f"db={tmp_path / 'ask.sqlite'}", "env=kitchen", "method=blrhac_bayes",
                    "adapt.bayes_precision=0.3", "ask_epsilon=0.000001")
    try:
        with sync_playwright() as playwright:
            context = playwright.chromium.launch_persistent_context(
                str(tmp_path / "profile"), executable_path=CHROMIUM, args=ARGS, headless=True)
            page = context.new_page()
            page.goto(server.url + "/")
            expect(page.locator("#rack button.object")).to_have_count(8)
            page.keyboard.press("1")
            expect(page.locator("#surface-hint")).to_contain_text("not sure: where does the")
            expect(page.locator(".cell.proposed")).to_have_count(0)
            expect(page.locator("#accept")).to_be_disabled()
            assert serious_violations(page) == []
            page.keyboard.press("Enter")  # nothing to accept
            expect(page.locator(".cell.occupied")).to_have_count(0)
            page.locator(".cell.vacant.choosable").first.click()
            expect(page.locator(".cell.occupied")).to_have_count(1)
            context.close()
    finally:
        server.kill()


# ---------------------------------------------------------------------- a study online (issue 43)
SECRET = "researcher secret"
COMPLETE = "https://platform.example/complete"


@pytest.fixture(scope="module")
def crowd_server(tmp_path_factory, kitchen_checkpoint):
    """A Prolific-style study (PROLIFIC_PID, STUDY_ID, SESSION_ID, a completion redirect), within subjects, a
    practice and one episode per condition: the tests below share it, each with ids of its own."""
    need_chromium()
    from test_study import study_file

    root = tmp_path_factory.mktemp("crowd-browser")
    platform = {"id_parameter": "PROLIFIC_PID", "parameters": ["STUDY_ID", "SESSION_ID"],
                "completion_url": COMPLETE + "?cc={code}&pid={participant}"}
    questionnaire = [{"id": "helpful", "text": "The assistant was helpful.", "kind": "likert", "points": 7},
                     {"id": "comments", "text": "Anything else?", "kind": "text"}]
    path = study_file(root, kitchen_checkpoint, assignment="within", episodes=1, practice_episodes=1, platform=platform,
                      questionnaire=questionnaire)
    server = Server(f"study={path}", f"db={root / 'crowd.sqlite'}", env={"BLRHAC_PASSWORD": SECRET})
    yield server
    server.kill()


@pytest.fixture()
def browser(tmp_path):
    """One chromium (a fresh profile per context: contexts are separate browsers)."""
    with sync_playwright() as playwright:
        chromium = playwright.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
        yield chromium
        chromium.close()


def play_part(page, lose_last: bool = False) -> None:
    """One episode by keyboard; ``lose_last``: the server gets the last correction, its answer never arrives."""
    for t in range(8):
        page.keyboard.press("1")
        expect(page.locator(".cell.proposed")).to_have_count(1)
        if t == 7 and lose_last:
            page.route("**/api/session/correct", lambda route: (route.fetch(), route.abort()))
        page.keyboard.press("Enter")
        if t == 7 and lose_last:  # (the route waits for the server's answer first: slow on a loaded machine)
            expect(page.locator("#status")).to_contain_text("cannot be reached", timeout=30_000)
            page.unroute("**/api/session/correct")
            expect(page.locator("#status")).to_contain_text("Reconnected", timeout=30_000)
        else:
            expect(page.locator(".cell.occupied")).to_have_count(t + 1)


def participants(server) -> list[dict]:
    return httpx.get(server.url + "/api/researcher/participants", auth=("researcher", SECRET)).json()["participants"]


@pytest.mark.cost(9)
def test_a_prolific_participant_goes_through_though_answers_are_lost_at_part_boundaries(crowd_server, browser):
    """Holes 6, 12, 13, 14 and item 2: a malformed id says so; a lost answer at the end of the practice or of the
    last part reads the participant back (the next part starts, the questionnaire shows) with no reload; the
    header keeps "Part 1 of 2" at its end; at 390 px the 7-point row holds one line of 44 x 44 px tap targets and
    "suggested" is not broken mid-word; the end is the completion code, then the platform's completion URL."""
    server = crowd_server
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    page = context.new_page()
    errors = []
    page.on("pageerror", lambda err: errors.append(str(err)))
    for bad in ("a b", "j\u00f6rg", "x" * 65, "-1-1"):
        page.goto(server.url + "/?PROLIFIC_PID=" + bad.replace(" ", "%20"))
        expect(page.locator("#stage-title")).to_have_text("This link is not valid")
        expect(page.locator("#stage-text")).to_contain_text("not one this study accepts")
        expect(page.locator("#episode-label")).not_to_contain_text("connecting")
        assert serious_violations(page) == []
    assert participants(server) == [] or all(p["participant"] != "a b" for p in participants(server))
    page.goto(server.url + "/?PROLIFIC_PID=5f3e9a1b&STUDY_ID=st42&SESSION_ID=se7")
    page.click("text=I agree to take part")
    page.click("text=Start")
    expect(page.locator("#episode-label")).to_contain_text("Practice")
    play_part(page, lose_last=True)  # the practice's last answer is lost: part 1 must start by itself
    expect(page.locator("#episode-label")).to_contain_text("Part 1 of 2 \u00b7 Episode 1 of 1 \u00b7 0 of 8 placed")
    expect(page.locator("#rack button.object")).to_have_count(8)
    page.set_viewport_size({"width": 390, "height": 844})
    page.keyboard.press("1")
    expect(page.locator(".cell.proposed .item")).to_contain_text("suggested for the")
    lines = page.evaluate("""() => {  // how many lines the word 'suggested' takes in its cell
        const node = document.querySelector('.cell.proposed .item').firstChild;
        const range = document.createRange(); range.setStart(node, 0); range.setEnd(node, 'suggested'.length);
        return new Set([...range.getClientRects()].map((r) => Math.round(r.top))).size; }""")
    assert lines == 1  # never broken mid-word
    page.keyboard.press("Enter")
    expect(page.locator(".cell.occupied")).to_have_count(1)
    page.set_viewport_size({"width": 1280, "height": 800})
    for t in range(1, 8):
        page.keyboard.press("1")
        expect(page.locator(".cell.proposed")).to_have_count(1)
        page.keyboard.press("Enter")
        expect(page.locator(".cell.occupied")).to_have_count(t + 1)
    expect(page.locator("#episode-label")).to_contain_text("Part 1 of 2 \u00b7 Episode 1 of 1 finished")
    page.locator("#next").click()
    expect(page.locator("#episode-label")).to_contain_text("Part 2 of 2")
    play_part(page, lose_last=True)  # the last part's last answer is lost: the questionnaire must show
    expect(page.locator("#stage-title")).to_have_text("A few questions")
    page.set_viewport_size({"width": 390, "height": 844})
    assert page.evaluate("document.documentElement.scrollWidth") <= 390
    boxes = [page.locator(f'#questionnaire label:has(input[name="helpful"][value="{k}"])').bounding_box() for k in range(1, 8)]
    assert len({round(b["y"]) for b in boxes}) == 1  # one row, whatever the width
    assert all(b["height"] >= 44 and b["width"] >= 44 for b in boxes), boxes  # WCAG 2.5.5's 44 x 44 px targets
    assert serious_violations(page) == []
    page.route(COMPLETE + "**", lambda route: route.fulfill(body="<title>completed</title>", content_type="text/html"))
    page.locator('#questionnaire label:has(input[name="helpful"][value="4"])').click()
    page.click("#questionnaire button[type=submit]")
    expect(page.locator("#completion-code")).to_have_text("C0FFEE")
    page.wait_for_url(COMPLETE + "?cc=C0FFEE&pid=5f3e9a1b", timeout=10_000)
    assert not errors, errors
    context.close()
    (p,) = [p for p in participants(server) if p["participant"] == "5f3e9a1b"]
    assert p["stage"] == "done" and p["parameters"] == {"STUDY_ID": "st42", "SESSION_ID": "se7"} and p["answers"] == {"helpful": 4}


@pytest.mark.cost(7)
def test_one_id_in_two_browsers_is_one_participant_and_a_stale_page_catches_up(crowd_server, browser):
    """Hole 5: the same PROLIFIC_PID in two browsers is one participant (one condition order); the page left
    behind re-reads where the participant is when the server refuses its click, instead of showing a raw error."""
    server = crowd_server
    first, second = (browser.new_context().new_page() for _ in range(2))
    for page in (first, second):
        page.goto(server.url + "/?PROLIFIC_PID=twice01")
        expect(page.locator("#stage-title")).to_have_text("Before you start")
    assert [p["participant"] for p in participants(server)].count("twice01") == 1
    first.click("text=I agree to take part")
    expect(first.locator("#stage-title")).to_have_text("How it works")
    second.click("text=I agree to take part")  # stale: already agreed in the first browser
    expect(second.locator("#stage-title")).to_have_text("How it works")
    expect(second.locator("#status")).to_contain_text("This page was behind")
    second.click("text=Start")
    expect(second.locator("#rack button.object")).to_have_count(8)
    first.click("text=Start")  # stale again: the second browser started the practice
    expect(first.locator("#episode-label")).to_contain_text("Practice \u00b7 Episode 1 of 1 \u00b7 0 of 8 placed")
    first.keyboard.press("1")
    expect(first.locator(".cell.proposed")).to_have_count(1)
    first.keyboard.press("Enter")
    expect(first.locator(".cell.occupied")).to_have_count(1)
    first.keyboard.press("1")  # a proposal pending in the first browser
    expect(first.locator(".cell.proposed")).to_have_count(1)
    pending = first.locator("#rack button.selected").get_attribute("data-object")
    other = second.locator(f'#rack button.object:not([data-object="{pending}"])').first
    other.click()  # the second browser, behind, picks another object: refused, then caught up
    expect(second.locator("#status")).to_contain_text("This page was behind")
    expect(second.locator("#episode-label")).to_contain_text("1 of 8 placed")
    expect(second.locator(".cell.proposed")).to_have_count(1)
    expect(second.locator(".cell.occupied")).to_have_count(1)
    (p,) = [p for p in participants(server) if p["participant"] == "twice01"]
    assert p["stage"] == "part" and len(p["sessions"]) == 1


@pytest.mark.cost(7)
def test_the_lab_hands_over_without_the_researchers_login_and_answers_stay_in_order(crowd_server, browser):
    """Holes 4 and 11: the researcher logs in with the form; "Next participant on this computer" logs out, so the
    participant who opens /researcher gets the form and no data (the API says 401); an answer with U+202E shows
    the mark and reorders nothing around it."""
    server = crowd_server
    client = httpx.Client(base_url=server.url)
    r = client.post("/api/participants", json={"participant": "rlo01"})
    h = {"Authorization": "Bearer " + r.json()["token"]}
    client.post("/api/participant/consent", json={"agree": True}, headers=h)
    client.post("/api/participant/instructions", json={}, headers=h)
    for _ in range(3):
        view = client.post("/api/session/episodes", json={}, headers=h).json()
        for obj in view["rack"]:
            p = client.post("/api/session/propose", json={"object": obj}, headers=h).json()
            client.post("/api/session/correct", json={"location": p["location"]}, headers=h)
    answers = {"helpful": 4, "comments": "\u202eIt learned fast"}
    assert client.post("/api/participant/questionnaire", json={"answers": answers}, headers=h).status_code == 200
    page = browser.new_context().new_page()
    page.goto(server.url + "/researcher")
    expect(page.locator("#login")).to_be_visible()
    expect(page.locator("#participants tr")).to_have_count(0)
    log_in(page, server.url, SECRET)
    row = page.locator("#participants tr", has_text="rlo01")
    expect(row).to_contain_text("U+202E")
    order = page.evaluate("""(td) => {  // is each key drawn left to right: its first letter left of its last?
        const out = {};
        for (const key of ['helpful', 'comments']) {
          const walker = document.createTreeWalker(td, NodeFilter.SHOW_TEXT);
          for (let node; (node = walker.nextNode());) {
            const at = node.textContent.indexOf(key);
            if (at < 0) continue;
            const box = (i) => { const r = document.createRange(); r.setStart(node, i); r.setEnd(node, i + 1); return r.getBoundingClientRect().left; };
            out[key] = box(at) < box(at + key.length - 1);
          }
        }
        return out; }""", row.locator("td").nth(4).element_handle())
    assert order == {"helpful": True, "comments": True}
    assert serious_violations(page) == []
    page.fill("#participant-id", "lab02")
    page.click("text=Start their session")
    expect(page).to_have_url(server.url + "/?PROLIFIC_PID=lab02")
    expect(page.locator("#stage-title")).to_have_text("Before you start")
    page.goto(server.url + "/researcher")  # the participant tries the researcher's page
    expect(page.locator("#login")).to_be_visible()
    expect(page.locator("#participants tr")).to_have_count(0)
    statuses = page.evaluate("""async () => [
        (await fetch('/api/researcher/participants')).status,
        (await fetch('/api/researcher/questionnaire.csv')).status,
        (await fetch('/api/researcher/participants/x', {method: 'DELETE'})).status]""")
    assert statuses == [401, 401, 401]


@pytest.mark.cost(6)
def test_a_location_holding_several_objects_shows_them_and_its_free_places(tmp_path, shelves_preset, shelves_checkpoint):
    """SHELVES (3 shelves of 2 places, 5 objects): a shelf lists what it holds and how many places are free; it
    stays choosable until full, then takes nothing more; the episode ends with one place free."""
    with served_page(tmp_path, f"checkpoint={shelves_checkpoint}", f"db={tmp_path / 'sessions.sqlite'}",
                     f"env={shelves_preset}") as (page, server, errors):
        expect(page.locator("#rack button.object")).to_have_count(5)
        expect(page.locator(".cell")).to_have_count(3)
        expect(page.locator(".cell .places")).to_have_text(["2 of 2 places free"] * 3)
        top = page.locator('.cell[data-location="0"]')
        names = []
        for t in range(2):  # two objects onto the top shelf, whatever was suggested
            choice = page.locator("#rack button.object:not([disabled])").first
            names.append(choice.inner_text())
            choice.click()
            expect(page.locator(".cell.proposed")).to_have_count(1)
            if t == 0:
                assert serious_violations(page) == []
            if top.get_attribute("class").split().count("proposed"):
                page.locator("#accept").click()
            else:
                top.click()
            expect(top.locator(".item")).to_have_text(names)
            if t == 0:
                expect(top).to_have_class(re.compile(r"\bvacant\b.*\bholding\b"))
                expect(top.locator(".places")).to_have_text("1 of 2 places free")
        expect(top).to_have_class(re.compile(r"\boccupied\b"))
        expect(top.locator(".places")).to_have_text("full (2 of 2)")
        expect(top.locator(".item.accepted, .item.corrected")).to_have_count(2)
        page.locator("#rack button.object:not([disabled])").first.click()
        expect(page.locator(".cell.proposed")).to_have_count(1)
        expect(top).to_be_disabled()  # full: no free place to offer
        assert page.locator(".cell.proposed").get_attribute("data-location") != "0"
        assert serious_violations(page) == []
        for t in range(3):
            if t:
                page.locator("#rack button.object:not([disabled])").first.click()
                expect(page.locator(".cell.proposed")).to_have_count(1)
            page.locator("#accept").click()
        expect(page.locator("#summary-title")).to_have_text("Episode 1 finished")
        expect(page.locator(".cell .item:not(.suggestion)")).to_have_count(5)
        free = [page.locator(f'.cell[data-location="{l}"] .places').inner_text() for l in range(3)]
        assert sorted(free) == ["1 of 2 places free", "full (2 of 2)", "full (2 of 2)"]
        page.reload()  # what the page drew is the server's view of the session
        expect(page.locator(".cell .item")).to_have_count(5)
        expect(top.locator(".item")).to_have_text(names)
