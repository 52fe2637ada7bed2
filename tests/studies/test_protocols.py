"""The evaluation protocols (issue 16): which options each study reads, and which runs the protocols share."""

import pytest

from blrhac_rl.agents.methods import METHODS
from blrhac_rl.errors import ConfigError
from blrhac_rl.modules.model import ModelConfig
from blrhac_rl.studies.adaptation_study import plan_variants
from blrhac_rl.studies.config import AdaptConfig, AdaptParams, ZeroShotConfig
from blrhac_rl.studies.protocols import AUTHORS, PROTOCOLS, ProtocolOptions, expand_protocol


def test_both_is_ours_the_authors_and_each_option_of_the_study_alone():
    assert ZeroShotConfig(protocol="both").protocols == [
        "ours", "authors", "authors_history_padding", "authors_rack", "authors_bc_mask", "authors_theta_loss"]
    assert AdaptConfig(protocol="both").protocols == [
        "ours", "authors", "authors_history_padding", "authors_rack", "authors_warm_start", "authors_switch_alpha",
        "authors_switch_schedule", "authors_ot_acting", "authors_theta_index", "authors_stationary_schedule",
        "authors_finetune_loss", "authors_theta_loss"]
    for name in expand_protocol("both"):
        assert name in PROTOCOLS
    with pytest.raises(ConfigError, match="protocol"):
        expand_protocol("theirs")


def test_the_options_map_onto_the_model_and_the_agents_settings():
    base = AdaptParams()
    assert AUTHORS.params(base, "stationary").warm_start_init == "authors"
    nonstationary = AUTHORS.params(base, "nonstationary")
    assert (nonstationary.warm_start_init, nonstationary.lr) == ("authors_sum", 1.0)
    assert ProtocolOptions().params(base, "nonstationary") is base
    alpha = PROTOCOLS["authors_switch_alpha"]
    assert alpha.params(base, "stationary") is base and alpha.params(base, "nonstationary").lr == 1.0
    blocks = PROTOCOLS["authors_switch_schedule"]
    assert blocks.params(base, "stationary") is base
    theirs = blocks.params(base, "nonstationary")
    assert (theirs.switch_schedule, theirs.ot_finetune, theirs.lr) == ("blocks", "first_episode", base.lr)
    assert [theirs.protocol("nonstationary", m).block for m in ("blrhac", "linear", "online_transformer")] == [4, 4, 2]
    assert theirs.protocol("stationary", "blrhac").block == 0 and base.protocol("nonstationary", "blrhac").block == 0
    prior, no_prior = ModelConfig(head="prior"), ModelConfig(head="no_prior")
    assert AUTHORS.model(prior).variant == "first_step-first_sequence_rack"
    assert AUTHORS.model(no_prior).variant == "first_step-first_sequence_rack-unmasked"
    rack = PROTOCOLS["authors_rack"]  # their generator's rack: what both heads are shown
    assert rack.model(prior).variant == rack.model(no_prior).variant == "first_sequence_rack"
    assert PROTOCOLS["authors_bc_mask"].model(prior).variant == ""  # a theta head is masked under every protocol
    tokens = PROTOCOLS["authors_bc_tokens"]  # their head's 208 outputs, not in "both" until measured
    assert tokens.model(no_prior).variant == "unmasked-208outputs" and tokens.model(prior).variant == ""
    assert "authors_bc_tokens" not in expand_protocol("both") and AUTHORS.model(no_prior).head_outputs == 0
    # their theta loss (fact 14) trains the theta heads; the no-prior heads keep BC, a head's own loss stays its own
    assert [AUTHORS.pretraining_loss(h) for h in ("prior", "no_prior", "prior_bayes")] == ["authors_future", "bc", "marginal"]
    assert [ProtocolOptions().pretraining_loss(h) for h in ("prior", "no_prior", "prior_bayes")] == ["bc", "bc", "marginal"]


def test_protocols_share_every_run_whose_params_agree_on_what_the_method_reads():
    cfg = AdaptConfig(protocol="both", adapt=AdaptParams(methods=["linear", "blrhac", "online_transformer", "blrhac_once"]))
    variants, alias = plan_variants(cfg, cfg.adapt)
    def read(v, name, default="-"):
        return getattr(v.params, name) if name in METHODS[v.method].reads else default

    runs = {
        (v.method, v.params.switch_schedule, v.params.stationary_schedule, v.params.lr, read(v, "warm_start_init"), read(v, "psi_rack", "episode"),
         read(v, "psi_padding", "left_pad"), read(v, "ot_acting", "live"), read(v, "theta_index", "person"),
         read(v, "finetune_loss", "bc_mean"), read(v, "psi_pretraining", "bc")): sorted(v.settings)
        for v in variants
    }
    # the authors' rack (fact 8) and padding (fact 1): psi trained and shown their generator's rack, their windows;
    # their Online Transformer acts with a table per step index (fact 10); their stationary Linear and BLR-HAC keep
    # a theta_hat per step index (fact 12); their stationary runs reload every second person (fact 11)
    # and they fine-tune psi with their summed, unmasked loss in train mode (fact 13)
    first, pad, ours, table, step, pairs = "first_sequence", "first_step", "left_pad", "step_table", "step", "pairs"
    mean, theirs = "bc_mean", "authors_sum"
    bc_, future = "bc", "authors_future"  # and psi's theta head pretrained with their loss (fact 14)
    both = ["nonstationary", "stationary"]
    assert runs == {
        ("linear", "partner", "person", 10.0, "-", "episode", ours, "live", "person", mean, bc_): both,
        ("linear", "partner", "person", 1.0, "-", "episode", ours, "live", "person", mean, bc_): ["nonstationary"],  # Linear reads no warm start and no psi
        ("linear", "blocks", "person", 10.0, "-", "episode", ours, "live", "person", mean, bc_): ["nonstationary"],
        ("linear", "blocks", "person", 1.0, "-", "episode", ours, "live", "person", mean, bc_): ["nonstationary"],
        ("linear", "partner", "person", 10.0, "-", "episode", ours, "live", step, mean, bc_): ["stationary"],  # fact 12 alone
        ("linear", "partner", pairs, 10.0, "-", "episode", ours, "live", step, mean, bc_): ["stationary"],  # the authors'
        ("linear", "partner", pairs, 10.0, "-", "episode", ours, "live", "person", mean, bc_): ["stationary"],  # fact 11 alone
        ("blrhac", "partner", "person", 10.0, "last", "episode", ours, "live", "person", mean, bc_): both,  # ours, and the Online Transformer's acting
        ("blrhac", "partner", "person", 10.0, "last", "episode", pad, "live", "person", mean, bc_): both,  # the padding alone
        ("blrhac", "partner", "person", 10.0, "last", first, ours, "live", "person", mean, bc_): both,  # the rack alone
        ("blrhac", "partner", "person", 10.0, "authors", "episode", ours, "live", "person", mean, bc_): ["stationary"],
        ("blrhac", "partner", pairs, 10.0, "authors", first, pad, "live", step, theirs, future): ["stationary"],  # the authors'
        ("blrhac", "partner", pairs, 10.0, "last", "episode", ours, "live", "person", mean, bc_): ["stationary"],  # fact 11 alone
        ("blrhac", "partner", "person", 10.0, "last", "episode", ours, "live", step, mean, bc_): ["stationary"],  # fact 12 alone
        ("blrhac", "partner", "person", 10.0, "authors_sum", "episode", ours, "live", "person", mean, bc_): ["nonstationary"],
        ("blrhac", "partner", "person", 1.0, "last", "episode", ours, "live", "person", mean, bc_): ["nonstationary"],
        ("blrhac", "blocks", "person", 10.0, "last", "episode", ours, "live", "person", mean, bc_): ["nonstationary"],
        ("blrhac", "blocks", "person", 1.0, "authors_sum", first, pad, "live", "person", theirs, future): ["nonstationary"],  # the authors'
        ("online_transformer", "partner", "person", 10.0, "-", "episode", ours, "live", "person", mean, bc_): both,  # ours and 2 options
        ("online_transformer", "partner", "person", 10.0, "-", "episode", pad, "live", "person", mean, bc_): both,  # the padding alone
        ("online_transformer", "partner", "person", 10.0, "-", first, ours, "live", "person", mean, bc_): both,  # the rack alone
        ("online_transformer", "partner", "person", 10.0, "-", "episode", ours, table, "person", mean, bc_): both,  # the acting alone
        ("online_transformer", "partner", pairs, 10.0, "-", first, pad, table, "person", theirs, future): ["stationary"],  # the authors'
        ("online_transformer", "partner", pairs, 10.0, "-", "episode", ours, "live", "person", mean, bc_): ["stationary"],  # fact 11 alone
        ("online_transformer", "blocks", "person", 10.0, "-", "episode", ours, "live", "person", mean, bc_): ["nonstationary"],  # the schedule alone
        ("online_transformer", "blocks", "person", 1.0, "-", first, pad, table, "person", theirs, future): ["nonstationary"],  # the authors'
        ("blrhac", "partner", "person", 10.0, "last", "episode", ours, "live", "person", theirs, bc_): both,  # the loss alone: the numbers of ours, its warm start reads it only with init="authors"
        ("online_transformer", "partner", "person", 10.0, "-", "episode", ours, "live", "person", theirs, bc_): both,  # the loss alone
        ("blrhac", "partner", "person", 10.0, "last", "episode", ours, "live", "person", mean, future): both,  # psi's pretraining alone
        ("online_transformer", "partner", "person", 10.0, "-", "episode", ours, "live", "person", mean, future): both,  # psi's pretraining alone
        ("blrhac_once", "partner", "person", 10.0, "last", "episode", ours, "live", "person", mean, bc_): both,  # an ablation: ours only
    }
    ot = {p: alias[(p, "online_transformer", "nonstationary")] for p in cfg.protocols}
    assert ot["ours"] == ot["authors_warm_start"] == ot["authors_switch_alpha"] == alias[("ours", "online_transformer", "stationary")]
    assert ot["authors_switch_schedule"] != ot["ours"] and ot["authors"] not in (ot["ours"], ot["authors_switch_schedule"])
    stationary = {p: alias[(p, "online_transformer", "stationary")] for p in ("authors", "authors_rack", "authors_history_padding")}
    assert len(set(stationary.values())) == 3  # the authors' psi is trained with their rack and their padding
    assert ("authors", "blrhac_once", "stationary") not in alias
