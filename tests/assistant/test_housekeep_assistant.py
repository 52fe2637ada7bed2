"""The live assistant on a Housekeep preset: the example study file validates, and a real browser shows the data's
object and receptacle names and plays an episode into receptacles of two places."""

import os
from pathlib import Path

import pytest
import yaml
from playwright.sync_api import expect, sync_playwright
from server_process import Server

from blrhac_rl.assistant.study import load_study
from blrhac_rl.data import DatasetScale
from blrhac_rl.modules.model import ModelConfig
from blrhac_rl.presets import load_preset
from tiny_models import train_tiny

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = os.environ.get("BLRHAC_CHROMIUM", "/usr/bin/chromium")
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--no-first-run"]
TINY = DatasetScale.of("tiny", train=(40, 4), others=(10, 2))
TRANSFORMER = ModelConfig(backbone="transformer", head="prior", history=12, d_model=16, num_layers=1, num_heads=2)


@pytest.fixture(scope="module")
def housekeep_checkpoint(tmp_path_factory) -> Path:
    return train_tiny("housekeep_kitchen", TRANSFORMER, tmp_path_factory.mktemp("assistant-housekeep"), TINY, 20,
                      eval_windows=64)


def test_the_housekeep_study_file_loads(housekeep_checkpoint, tmp_path):
    raw = yaml.safe_load((ROOT / "studies" / "housekeep-kitchen-pilot.yaml").read_text())
    for condition in raw["conditions"]:
        if "checkpoint" in condition:
            condition["checkpoint"] = str(housekeep_checkpoint)
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(raw))
    study = load_study(tmp_path / "s.yaml")
    assert study.preset.name == "housekeep_kitchen" and [c.name for c in study.conditions] == ["blrhac", "linear"]


def _label(name: str) -> str:
    return name.replace("_", " ")


@pytest.mark.cost(5)
def test_the_page_shows_the_datas_names_and_plays_an_episode(tmp_path):
    if not Path(CHROMIUM).is_file():
        pytest.fail(f"{CHROMIUM} is missing: install it with `apt-get install chromium` or set BLRHAC_CHROMIUM (README)")
    preset = load_preset("housekeep_kitchen")
    server = Server("env=housekeep_kitchen", "method=linear", f"db={tmp_path / 'sessions.sqlite'}")
    try:
        with sync_playwright() as playwright:
            context = playwright.chromium.launch_persistent_context(
                str(tmp_path / "profile"), executable_path=CHROMIUM, args=ARGS, headless=True,
                viewport={"width": 1100, "height": 900})
            page = context.new_page()
            errors = []
            page.on("pageerror", lambda err: errors.append(str(err)))
            page.goto(server.url + "/")
            rack = page.locator("#rack button.object")
            expect(rack).to_have_count(preset.horizon)
            names = {_label(n) for n in preset.object_names}
            assert all(any(n in text for n in names) for text in rack.all_inner_texts())
            shown = set(page.locator(".cell .name").all_inner_texts())
            assert {_label(n) for n in preset.location_names} <= shown  # fridge, top cabinet, ... from the data
            expect(page.locator(".cell .places")).to_have_text(["2 of 2 places free"] * preset.num_locations)
            for t in range(preset.horizon):  # the whole episode: pick the first object, accept the suggestion
                page.locator("#rack button.object:not([disabled])").first.click()
                expect(page.locator(".cell.proposed")).to_have_count(1)
                page.locator("#accept").click()
                expect(page.locator(".cell .item:not(.suggestion)")).to_have_count(t + 1)
            expect(page.locator("#summary-title")).to_have_text("Episode 1 finished")
            context.close()
            assert not errors, errors
    finally:
        server.kill()
