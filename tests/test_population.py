"""The preference population: reproducible, split as the paper says, and individuals really spread by sigma."""

import numpy as np
import pytest
import torch

from blrhac_rl.population import far_mode_index, make_population
from blrhac_rl.presets import SPLITS, PresetError, available_presets, load_preset


def _same(a, b):
    assert torch.equal(a.centres, b.centres)
    assert a.far_mode == b.far_mode
    for split in SPLITS:
        assert torch.equal(a[split].theta, b[split].theta)
        assert torch.equal(a[split].mode_id, b[split].mode_id)


def test_same_seed_same_population():
    _same(make_population("small", 3), make_population("small", 3))


def test_different_seeds_differ():
    a, b = make_population("small", 0), make_population("small", 1)
    assert not torch.equal(a.centres, b.centres)
    for split in SPLITS:
        assert not torch.equal(a[split].theta, b[split].theta)


MODE_PRESETS = [name for name in available_presets() if load_preset(name).population.kind == "modes"]


@pytest.mark.parametrize("name", MODE_PRESETS)
def test_split_sizes_shapes_and_modes(name):
    preset = load_preset(name)
    pop = make_population(preset, 0)
    cfg = preset.population
    shape = (preset.num_objects, preset.num_locations)
    assert pop.centres.shape == (cfg.num_modes, *shape)
    assert pop.centres.min() >= -1 and pop.centres.max() <= 1
    assert sorted((*pop.near_modes, pop.far_mode)) == list(range(cfg.num_modes))
    for split in SPLITS:
        assert pop[split].theta.shape == (cfg.split_size(split), *shape)
        assert len(pop[split]) == cfg.split_size(split)
        assert torch.isfinite(pop[split].theta).all()
    assert (pop["test_far"].mode_id == pop.far_mode).all()
    for split in ("train", "eval", "test"):
        assert set(pop[split].mode_id.tolist()) == set(pop.near_modes)
    counts = torch.bincount(pop["train"].mode_id, minlength=cfg.num_modes)
    assert counts[pop.far_mode] == 0
    assert [int(counts[m]) for m in pop.near_modes] == [cfg.train // len(pop.near_modes)] * 4
    assert torch.equal(pop.mean_theta, pop["train"].theta.mean(0))


def test_splits_hold_distinct_people():
    pop = make_population("small", 0)
    assert not torch.equal(pop["eval"].theta, pop["test"].theta)
    train_flat = pop["train"].theta.flatten(1)
    assert torch.cdist(pop["test"].theta.flatten(1), train_flat).min() > 0


def test_far_mode_is_the_centre_farthest_from_the_others():
    pop = make_population("medium", 5)
    flat = pop.centres.flatten(1).double().numpy()
    mean_dist = [
        np.mean([np.linalg.norm(flat[i] - flat[j]) for j in range(len(flat)) if j != i]) for i in range(len(flat))
    ]
    assert pop.far_mode == int(np.argmax(mean_dist))


def test_far_mode_index_on_hand_made_centres():
    centres = torch.zeros((4, 2, 2))
    centres[1] += 0.1
    centres[2] -= 0.1
    centres[3] = 5.0
    assert far_mode_index(centres) == 3


def test_sigma_zero_puts_everyone_on_their_centre():
    pop = make_population(load_preset("small").replace(population={"sigma": 0.0}), 0)
    for split in SPLITS:
        assert torch.equal(pop[split].theta, pop.centres[pop[split].mode_id])


def test_spread_follows_sigma():
    """The authors' code ignored sigma; here the spread around the centre must be sigma (and scale with it)."""
    small = load_preset("small")
    deviations = {}
    for sigma in (0.25, 1.0):
        pop = make_population(small.replace(population={"sigma": sigma}), 0)
        train = pop["train"]
        deviations[sigma] = train.theta - pop.centres[train.mode_id]
        assert abs(float(deviations[sigma].std()) - sigma) < 0.03 * sigma
        assert abs(float(deviations[sigma].mean())) < 0.03 * sigma
    torch.testing.assert_close(deviations[1.0], 4 * deviations[0.25])


def test_unknown_split_is_an_error():
    with pytest.raises(PresetError, match="split"):
        make_population("small", 0)["validation"]
