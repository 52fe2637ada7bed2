"""The ALPaCA-style pretraining loss: it reaches psi and the learned precision through the online filter, lowers
itself when trained, and the blrhac_alpaca agent starts from the precision it learned."""

import torch

from blrhac_rl.agents.bayes import BayesAgent
from blrhac_rl.data import DatasetScale, generate_dataset, load_dataset
from blrhac_rl.data.sampler import make_replay_buffer
from blrhac_rl.modules.model import ModelConfig, make_model
from blrhac_rl.objectives import make_bc_loss
from blrhac_rl.objectives.marginal import predictive

TINY = DatasetScale.of("tiny", train=(40, 4), others=(10, 2))
MODEL = ModelConfig(backbone="transformer", head="prior_bayes", history=8, d_model=16, num_layers=1, num_heads=2)


def test_the_loss_reaches_psi_and_the_precision_and_training_lowers_it(tmp_path):
    split = load_dataset(generate_dataset("small", TINY, 0, tmp_path / "small", progress=False))["train"]
    buffer = make_replay_buffer(split, 64, MODEL.history, seed=0)
    torch.manual_seed(0)
    model = make_model("small", MODEL)
    loss = make_bc_loss("marginal", model)
    batch = buffer.sample()
    out = loss(batch)
    out["loss_bc"].backward()
    assert model.module.head.log_precision.grad.abs().sum() > 0
    assert model.module.backbone.embed.weight.grad.abs().sum() > 0
    first = float(out["loss_bc"])
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-2)
    for _ in range(40):
        optimizer.zero_grad()
        loss(batch)["loss_bc"].backward()
        optimizer.step()
    assert float(loss(batch)["loss_bc"]) < first  # the same batch: the objective is being fitted


def test_the_predictive_widens_with_the_variance_and_the_agent_takes_the_learned_precision():
    row, mask = torch.tensor([[2.0, 0.0, -1.0]]), torch.tensor([[True, True, True]])
    sure, unsure = predictive(row, torch.full((1, 3), 100.0), mask).exp(), predictive(row, torch.full((1, 3), 0.1), mask).exp()
    assert sure[0, 0] > unsure[0, 0] > 1 / 3 and torch.allclose(sure.sum(), torch.tensor(1.0))
    model = make_model("small", MODEL)
    with torch.no_grad():
        model.module.head.log_precision.copy_(torch.log(torch.arange(1.0, 6.0)))
    agent = BayesAgent(model, 3, prior_precision=None)
    assert torch.allclose(agent.precision[2, 4], torch.arange(1.0, 6.0))
