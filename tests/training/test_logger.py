"""The loggers' fan-out into a real offline wandb run, and what ``log_env_packages`` lets it record."""

import pytest

from blrhac_rl.training.config import LoggerConfig
from blrhac_rl.training.logger import Loggers


@pytest.mark.parametrize("packages", [True, False])
def test_log_env_packages_decides_whether_wandb_records_the_installed_packages(tmp_path, monkeypatch, packages):
    monkeypatch.setenv("WANDB_MODE", "offline")
    loggers = Loggers(LoggerConfig(backends=["wandb", "csv"], log_env_packages=packages), tmp_path, "run")
    loggers.log_metrics({"train/loss": 1.0}, step=0)
    recorded = "env" in loggers.wandb_run.config.keys()
    loggers.close()
    (run,) = (tmp_path / "wandb").glob("offline-run-*")
    assert run.joinpath("run-" + run.name.rsplit("-", 1)[1] + ".wandb").is_file()
    assert recorded is packages  # torchrl's env metadata in the run's config
    assert (run / "files" / "requirements.txt").is_file() is packages  # wandb's own list of the installed packages
    assert list(tmp_path.rglob("*.csv")), "the csv backend wrote nothing"
