"""The evaluation protocols (issue 16): which options each study reads, and which runs the protocols share."""

import pytest

from blrhac_rl.agents.methods import METHODS, AgentParams
from blrhac_rl.errors import ConfigError
from blrhac_rl.modules.model import ModelConfig
from blrhac_rl.studies.adaptation_study import plan_variants
from blrhac_rl.studies.config import AdaptConfig, AdaptParams, ZeroShotConfig
from blrhac_rl.studies.protocols import AUTHORS, PROTOCOLS, ProtocolOptions, expand_protocol


def test_both_is_ours_the_authors_and_each_option_of_the_study_alone():
    assert ZeroShotConfig(protocol="both").protocols == ["ours", "authors", "authors_history_padding", "authors_bc_mask"]
    assert AdaptConfig(protocol="both").protocols == ["ours", "authors", "authors_warm_start", "authors_switch_alpha"]
    for name in expand_protocol("both"):
        assert name in PROTOCOLS
    with pytest.raises(ConfigError, match="protocol"):
        expand_protocol("theirs")


def test_the_options_map_onto_the_model_and_the_agents_settings():
    base = AgentParams()
    assert AUTHORS.params(base, "stationary").warm_start_init == "authors"
    nonstationary = AUTHORS.params(base, "nonstationary")
    assert (nonstationary.warm_start_init, nonstationary.lr) == ("authors_sum", 1.0)
    assert ProtocolOptions().params(base, "nonstationary") is base
    alpha = PROTOCOLS["authors_switch_alpha"]
    assert alpha.params(base, "stationary") is base and alpha.params(base, "nonstationary").lr == 1.0
    prior, no_prior = ModelConfig(head="prior"), ModelConfig(head="no_prior")
    assert AUTHORS.model(prior).variant == "first_step" and AUTHORS.model(no_prior).variant == "first_step-unmasked"
    assert PROTOCOLS["authors_bc_mask"].model(prior).variant == ""  # a theta head is masked under every protocol


def test_protocols_share_every_run_whose_params_agree_on_what_the_method_reads():
    cfg = AdaptConfig(protocol="both", adapt=AdaptParams(methods=["linear", "blrhac", "online_transformer", "blrhac_once"]))
    variants, alias = plan_variants(cfg, cfg.adapt)
    runs = {
        (v.method, v.params.lr, v.params.warm_start_init if "warm_start_init" in METHODS[v.method].reads else "-"):
            sorted(v.settings) for v in variants
    }
    assert runs == {
        ("linear", 10.0, "-"): ["nonstationary", "stationary"],
        ("linear", 1.0, "-"): ["nonstationary"],  # Linear reads no warm start: only alpha makes it another run
        ("blrhac", 10.0, "last"): ["nonstationary", "stationary"],
        ("blrhac", 10.0, "authors"): ["stationary"],
        ("blrhac", 10.0, "authors_sum"): ["nonstationary"],
        ("blrhac", 1.0, "last"): ["nonstationary"],
        ("blrhac", 1.0, "authors_sum"): ["nonstationary"],
        ("online_transformer", 10.0, "-"): ["nonstationary", "stationary"],  # one run for every protocol
        ("blrhac_once", 10.0, "last"): ["nonstationary", "stationary"],  # an ablation: ours only
    }
    assert {alias[(p, "online_transformer", "nonstationary")] for p in cfg.protocols} == {
        alias[("ours", "online_transformer", "stationary")]}
    assert ("authors", "blrhac_once", "stationary") not in alias
