"""The served agent is the studied agent: simulated people over HTTP get, episode by episode, the accuracy the
in-process adaptation protocol gives for the same method, seed and people."""

import json
import os

import pytest
import torch
from server_process import ROOT, Server

from blrhac_rl.agents.methods import make_agent
from blrhac_rl.evaluation.adaptation import Protocol, run_protocol
from blrhac_rl.population import make_population
from blrhac_rl.presets import load_preset
from recipe_process import run_recipe


@pytest.mark.parametrize("method,people", [("blrhac", 6), ("linear", 1)])
def test_simulated_clients_match_the_in_process_protocol(method, people, tmp_path, kitchen_checkpoint):
    episodes, seed = 3, 4
    server = Server(f"checkpoint={kitchen_checkpoint}", f"db={tmp_path / 'sessions.sqlite'}", "env=kitchen",
                    f"method={method}")
    try:
        env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
        done = run_recipe(
            "simulate_clients.py", f"url={server.url}", "env=kitchen", f"people={people}", f"episodes={episodes}",
            f"seed={seed}", f"out_dir={tmp_path / 'out'}", cwd=ROOT, env=env, timeout=300,
        )
        assert done.returncode == 0, done.stderr
    finally:
        server.kill()
    served = json.loads((tmp_path / "out" / "simulate_clients.json").read_text())
    preset = load_preset("kitchen")
    agent = make_agent(method, preset, people, checkpoints={"transformer-prior": kitchen_checkpoint}, seed=seed)
    studied = run_protocol(agent, make_population(preset, seed), "test", Protocol(episodes=episodes, switch_after=1), seed=seed,
                           num_people=people)
    assert served["episodes"] == [0, 1, 2, 3]
    assert torch.equal(torch.tensor(served["accuracy"], dtype=torch.float64), studied.accuracy)
    assert served["corrections"] == people * (episodes + 1) * preset.horizon
    assert 0 < min(served["latency_ms"]) and "round trips" in done.stdout
