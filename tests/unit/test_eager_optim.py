"""avatar.eager_optim: Adam built and stepped without importing torch._dynamo, with the same arithmetic.

The patched run happens in a fresh interpreter, as a stage runs (torch._dynamo is already imported in this
one); it writes its parameters and optimizer state, compared bit for bit with the same run on stock
torch.optim here.
"""

import os
import subprocess
import sys
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[2]

# A short run through every patched path: add_param_group (the constructor and a later group), zero_grad,
# step (two groups, a parameter without grad), state_dict, load_state_dict; AdamUniform beside Adam.
RUN = '''
import torch

def run(out=None):
    from avatar.geometry.large_steps import AdamUniform
    torch.manual_seed(0)
    a, b, c = (torch.nn.Parameter(torch.randn(*s)) for s in ((50, 3), (7,), (2,)))
    opt = torch.optim.Adam([{"params": [a], "lr": 0.01}], betas=(0.8, 0.99))
    opt.add_param_group({"params": [b, c], "lr": 0.1})
    uniform = AdamUniform([b], lr=0.05)
    for i in range(12):
        opt.zero_grad()
        uniform.zero_grad()
        ((a.sin() ** 2).sum() + (b ** 3).abs().sum()).backward()
        opt.step()
        uniform.step()
        if i == 5:
            opt.load_state_dict(opt.state_dict())
    grad_mode = torch.is_grad_enabled()
    return {"a": a.detach(), "b": b.detach(), "c": c.detach(), "state": opt.state_dict()["state"], "grad_mode": grad_mode}
'''


def run_stock() -> dict:
    scope = {}
    exec(RUN, scope)
    return scope["run"]()


def test_patched_adam_skips_dynamo_and_matches_stock_torch(tmp_path):
    script = RUN + f'''
import sys
from avatar.logs import stage_logging
with stage_logging({str(tmp_path / "stage.log")!r}, "probe", 1):  # what every stage process runs first
    result = run()
result["dynamo_imported"] = "torch._dynamo" in sys.modules
torch.save(result, {str(tmp_path / "patched.pt")!r})
'''
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path,
                         env=dict(os.environ, PYTHONPATH=str(REPO)))
    assert res.returncode == 0, res.stderr[-3000:]
    patched = torch.load(tmp_path / "patched.pt", weights_only=True)
    assert patched.pop("dynamo_imported") is False
    stock = run_stock()
    assert patched["grad_mode"] is stock["grad_mode"] is True
    for name in ("a", "b", "c"):
        assert torch.equal(patched[name], stock[name]), name
    assert stock["state"].keys() == patched["state"].keys()
    for key, state in stock["state"].items():
        for field, value in state.items():
            assert torch.equal(patched["state"][key][field], value), (key, field)


def test_patch_is_idempotent_and_keeps_a_hooked_step_hooked(monkeypatch):
    """Applied here, after Adams were built (Adam.step already wrapped for the profiler, torch._dynamo
    imported), and twice: the step stays hooked (step hooks still run) and computes as before."""
    from avatar.eager_optim import eager_optimizers

    stock = run_stock()
    monkeypatch.setattr(torch.optim.Adam, "step", torch.optim.Adam.step)  # restored after the test
    eager_optimizers()
    eager_optimizers()
    assert torch.optim.Adam.step.hooked and torch.optim.Adam.step.__wrapped__.eager
    p = torch.nn.Parameter(torch.ones(3))
    opt = torch.optim.Adam([p], lr=0.1)
    calls = []
    opt.register_step_post_hook(lambda *args: calls.append(1))
    p.sum().backward()
    opt.step()
    assert calls == [1] and torch.allclose(p.detach(), torch.full((3,), 0.9))  # Adam's first step moves by lr
    again = run_stock()
    for name in ("a", "b", "c"):
        assert torch.equal(again[name], stock[name]), name
