"""The loggers' fan-out into a real offline wandb run, read back from its file: the whole config, the preset under
its own key, and what ``log_env_packages`` lets it record (under ``packages``, never over the config's ``env``)."""

import pytest

from blrhac_rl.training.config import LoggerConfig, PretrainConfig
from blrhac_rl.training.logger import Loggers, logged_config

from wandb_records import config, history, offline_runs, run_record


@pytest.mark.parametrize("packages", [True, False])
def test_a_run_records_its_whole_config_and_the_packages_only_when_asked(tmp_path, monkeypatch, packages):
    monkeypatch.setenv("WANDB_MODE", "offline")
    cfg = PretrainConfig(env="small", loss={"name": "bc_smooth", "epsilon": 0.2}, out_dir=str(tmp_path))
    logger = LoggerConfig(backends=["wandb", "csv"], log_env_packages=packages, group="study").role("pretrain")
    loggers = Loggers(logger, tmp_path, "run", config=logged_config(cfg))
    loggers.log_metrics({"train/loss": 1.0}, step=0)
    loggers.close()
    (run,) = offline_runs(tmp_path)
    recorded = config(run)
    assert recorded["env"] == "small" and recorded["preset"]["name"] == "small"  # the preset under its own key
    assert recorded["preset"]["num_locations"] == 5 and recorded["loss"] == "bc_smooth@epsilon=0.2"
    assert recorded["optim"]["lr"] == cfg.optim.lr and "hydra" not in recorded
    assert ("packages" in recorded) is packages  # the installed packages, only when asked
    assert packages is False or "torch" in recorded["packages"]["packages"]
    assert (run / "files" / "requirements.txt").is_file() is packages  # wandb's own list of the installed packages
    record = run_record(run)
    assert (record.run_group, record.job_type, record.display_name) == ("study", "pretrain", "run")
    assert any(row.get("train/loss") == 1.0 for row in history(run))
    assert list(tmp_path.rglob("*.csv")), "the csv backend wrote nothing"


def test_a_configured_job_type_wins_over_the_runs_role():
    assert LoggerConfig(job_type="mine").role("pretrain").job_type == "mine"
    assert LoggerConfig().role("adapt").job_type == "adapt"
