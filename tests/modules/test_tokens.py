"""The shared vocabulary and the step embedding phi: sizes from the preset, token maps, padding, masking."""

import pytest
import torch

from blrhac_rl.modules.tokens import EMPTY, MASK, NUM_SPECIAL, PAD, StepEmbedding, Vocabulary
from blrhac_rl.presets import load_preset


@pytest.mark.parametrize("name, size", [("small", 8 + 5 + 5), ("medium", 8 + 10 + 10), ("kitchen", 8 + 8 + 12)])
def test_vocabulary_size_is_derived_from_the_preset(name, size):
    preset = load_preset(name)
    vocab = Vocabulary(preset.num_objects, preset.num_locations)
    assert vocab.size == len(vocab) == size


def test_token_maps_are_disjoint_vectorised_and_pad_negatives():
    vocab = Vocabulary(num_objects=12, num_locations=8)  # kitchen: O != L
    locs = vocab.location(torch.arange(8))
    objs = vocab.object(torch.arange(12))
    assert locs.tolist() == list(range(NUM_SPECIAL, NUM_SPECIAL + 8))
    assert objs.tolist() == list(range(NUM_SPECIAL + 8, NUM_SPECIAL + 20))
    assert int(objs.max()) == vocab.size - 1
    assert vocab.location(torch.tensor([[-1, 3]])).tolist() == [[PAD, NUM_SPECIAL + 3]]
    assert vocab.object(torch.tensor([-1])).tolist() == [PAD]
    rack = torch.tensor([[0, 1, 12, 0, 0, 0, 0, 0]])  # empty, type 0, type 11
    assert vocab.content(rack)[0, :3].tolist() == [EMPTY, NUM_SPECIAL + 8, NUM_SPECIAL + 8 + 11]
    corr = torch.tensor([[-1, 2, -1]])
    valid = torch.tensor([[False, True, True]])
    assert vocab.correction(corr, valid).tolist() == [[PAD, NUM_SPECIAL + 2, MASK]]


def test_bad_vocabulary_sizes_raise_named_errors():
    with pytest.raises(ValueError, match="num_objects"):
        Vocabulary(0, 5)
    with pytest.raises(ValueError, match="num_locations"):
        Vocabulary(5, 2.5)
    with pytest.raises(ValueError, match="token_dim"):
        StepEmbedding((5, 5), 0)


def random_history(o, l, b=6, k=7, seed=0):
    g = torch.Generator().manual_seed(seed)
    valid = torch.ones(b, k, dtype=torch.bool)
    valid[:, :3] = False
    obj = torch.randint(o, (b, k), generator=g)
    corr = torch.randint(l, (b, k), generator=g)
    corr[:, -1] = -1
    rack = torch.randint(o + 1, (b, k, l), generator=g)
    remaining = torch.randint(3, (b, k, o), generator=g)
    return obj, corr, rack, remaining, valid


def test_step_features_shape_padding_is_zero_and_current_correction_is_mask():
    o, l, d = 12, 8, 6
    phi = StepEmbedding((o, l), d)
    obj, corr, rack, remaining, valid = random_history(o, l)
    out = phi(obj, corr, rack, remaining, valid)
    assert out.shape == (6, 7, 3 * d) and phi.out_dim == 3 * d
    assert torch.equal(out[:, :3], torch.zeros_like(out[:, :3]))
    assert out[:, 3:].abs().sum(-1).gt(0).all()
    # Whatever the padded fields hold, padded steps embed the same (zero).
    obj2, corr2, rack2, rem2 = obj.clone(), corr.clone(), rack.clone(), remaining.clone()
    obj2[:, :3], corr2[:, :3], rack2[:, :3], rem2[:, :3] = -1, -1, 0, 0
    assert torch.equal(phi(obj2, corr2, rack2, rem2, valid), out)
    # The current step's a_c part is the MASK embedding, the others the corrected location's.
    mask_row = phi.embedding.weight[MASK]
    assert torch.equal(out[:, -1, 2 * d :], mask_row.expand(6, d))
    assert torch.equal(out[:, -2, 2 * d :], phi.embedding(phi.vocab.location(corr[:, -2])))
    assert torch.equal(out[:, -1, d : 2 * d], phi.embedding(phi.vocab.object(obj[:, -1])))
    assert torch.equal(phi.embedding.weight[PAD], torch.zeros(d))


def test_state_embedding_binds_contents_to_locations():
    """Same objects, different vacant locations: the state features differ (a plain bag would not)."""
    phi = StepEmbedding((3, 4), 8)
    remaining = torch.zeros(2, 3, dtype=torch.long)
    rack = torch.tensor([[1, 2, 0, 0], [0, 0, 2, 1]])
    s = phi.state(rack, remaining)
    assert s.shape == (2, 8)
    assert not torch.allclose(s[0], s[1])
    # Remaining instances are part of the state too.
    assert not torch.allclose(phi.state(rack[:1], torch.tensor([[1, 0, 0]])), s[:1])


def test_a_location_with_places_shows_what_it_holds_and_how_full_it_is():
    """psi's view of location 0 of capacity 3 holding a and b: E[loc 0] * (E[a] + E[b] + E[EMPTY]), whatever
    order a and b arrived in; a third object (no free place left) changes it."""
    from blrhac_rl.presets import places_of

    places = places_of((3, 1))
    phi = StepEmbedding(Vocabulary(3, 2, places), 8)
    emb, vocab = phi.embedding.weight, phi.vocab
    assert vocab.num_cells == 4 and phi.location_tokens.tolist() == [8, 8, 8, 9]
    a, b = 1, 2  # object types; the rack holds type + 1
    rack = torch.tensor([[a + 1, b + 1, 0, 0], [b + 1, a + 1, 0, 0], [a + 1, b + 1, 1, 0]])
    bag = phi.bound_bag(rack)
    loc0, loc1 = emb[vocab.location(0)], emb[vocab.location(1)]
    content = emb[vocab.object(a)] + emb[vocab.object(b)] + emb[EMPTY]
    torch.testing.assert_close(bag[0], loc0 * content + loc1 * emb[EMPTY])
    torch.testing.assert_close(bag[1], bag[0])  # arrival order is not seen
    assert not torch.allclose(bag[2], bag[0])  # full (no EMPTY left) is
    state = phi.state(rack, torch.zeros(3, 3, dtype=torch.long))
    torch.testing.assert_close(state[0], bag[0] / 2)  # 1/sqrt(S) over S = 4 cells
    assert vocab.step_tokens(torch.tensor([0]), torch.tensor([-1]), rack[:1], torch.tensor([True])).shape == (1, 6)


def test_bound_bag_equals_the_explicit_product_and_its_gradient():
    """The embedding_bag form of sum_l E[loc l] * E[content l] is the explicit product, value and gradient."""
    torch.manual_seed(0)
    phi = StepEmbedding((4, 6), 8)
    rack = torch.randint(0, 5, (3, 7, 6))
    bag = phi.bound_bag(rack)
    emb = phi.embedding
    explicit = (emb(phi.location_tokens) * emb(phi.vocab.content(rack))).sum(-2)
    assert bag.shape == (3, 7, 8)
    torch.testing.assert_close(bag, explicit)
    weights = torch.randn_like(bag)
    (grad_bag,) = torch.autograd.grad((bag * weights).sum(), emb.weight)
    (grad_explicit,) = torch.autograd.grad((explicit * weights).sum(), emb.weight)
    torch.testing.assert_close(grad_bag, grad_explicit)


def test_step_embedding_gradients_reach_the_shared_table():
    phi = StepEmbedding((5, 5), 4)
    obj, corr, rack, remaining, valid = random_history(5, 5)
    phi(obj, corr, rack, remaining, valid).sum().backward()
    grad = phi.embedding.weight.grad
    assert torch.isfinite(grad).all()
    assert grad[PAD].abs().sum() == 0  # padding gets no gradient
    assert grad[MASK].abs().sum() > 0 and grad[NUM_SPECIAL:].abs().sum() > 0
