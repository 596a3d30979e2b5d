"""avatar.train.loop on a toy least-squares stage: a killed and resumed run equals an uninterrupted one."""

import dataclasses

import numpy as np
import pytest
import torch

from avatar.io.pt import read_pt
from avatar.train.loop import Loop, Steps, check_finite, draw, set_rates


@dataclasses.dataclass
class ToyConfig:
    iterations: int = 10
    log_every: int = 3
    checkpoint_every: int = 4
    lr_schedule: str = "linear"
    seed: int = 0


class ToySteps(Steps):
    """Fit w [3] to y = X w on a batch of 4 of 16 rows drawn per step."""

    show = {"w0": ".3f"}

    def __init__(self, cfg: ToyConfig, die_at: int | None = None):
        gen = torch.Generator().manual_seed(0)
        self.X, self.y = torch.randn(16, 3, generator=gen), torch.randn(16, generator=gen)
        self.w = torch.nn.Parameter(torch.zeros(3))
        self.optimisers, self.rates = [torch.optim.Adam([self.w], lr=0.1)], [(0.1,)]
        self.cfg, self.die_at = cfg, die_at

    def terms(self, iteration):
        if iteration == self.die_at:
            raise KeyboardInterrupt("killed")
        ids = torch.as_tensor(draw(16, 4, self.cfg.seed, iteration))
        return {"fit": (self.X[ids] @ self.w - self.y[ids]).pow(2).mean(), "prior": 0.01 * self.w.pow(2).sum()}

    def save(self):
        return {"w": self.w.detach().clone(), "opt": self.optimisers[0].state_dict()}

    def load(self, state):
        with torch.no_grad():
            self.w.copy_(state["w"])
        self.optimisers[0].load_state_dict(state["opt"])

    def row(self):
        return {"w0": self.w[0].item()}


def train(tmp_path, die_at=None):
    cfg, inputs = ToyConfig(), {"data": tmp_path / "data.txt"}
    steps, loop = ToySteps(cfg, die_at), Loop("toy", cfg, tmp_path / "ckpt.pt", inputs)
    state = loop.resume()
    if state is not None:
        steps.load(state)
    loop.run(steps)
    return steps, loop


def test_resumed_run_equals_an_uninterrupted_one(tmp_path):
    (tmp_path / "data.txt").write_text("toy")
    full, full_loop = train(tmp_path)
    assert [r["iteration"] for r in full_loop.curves] == [0, 3, 6, 9]
    assert list(full_loop.final_loss) == ["iteration", "total", "fit", "prior", "w0"]
    full_loop.finish(tmp_path / "curves.csv", tmp_path / "curves.png")
    assert not (tmp_path / "ckpt.pt").exists() and (tmp_path / "curves.png").exists()

    with pytest.raises(KeyboardInterrupt):
        train(tmp_path, die_at=6)
    assert read_pt(tmp_path / "ckpt.pt")["iteration"] == 4
    resumed, loop = train(tmp_path)
    assert loop.start == 4
    assert torch.equal(resumed.w, full.w)
    assert loop.curves == full_loop.curves  # the rows before the checkpoint came back with it


def test_rates_follow_the_schedule_and_draws_the_seed():
    opt = torch.optim.Adam([{"params": [torch.nn.Parameter(torch.zeros(1))], "lr": 1.0},
                            {"params": [torch.nn.Parameter(torch.zeros(1))], "lr": 1.0}])
    set_rates([opt], [(0.2, 0.4)], "linear", 5, 10)
    assert [g["lr"] for g in opt.param_groups] == [0.2 * 0.5, 0.4 * 0.5]
    assert np.array_equal(draw(9, 4, 3, 7), np.random.default_rng([3, 7]).choice(9, size=4, replace=False))
    assert len(draw(3, 5, 0, 0)) == 3


def test_non_finite_loss_names_the_stage_and_iteration():
    with pytest.raises(FloatingPointError, match=r"toy: loss became nan at iteration 7: \{'a': nan\}"):
        check_finite("toy", torch.tensor(float("nan")), 7, {"a": torch.tensor(float("nan"))})
    check_finite("toy", torch.tensor(1.0))
