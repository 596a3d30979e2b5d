"""stage_logging: one log file per stage, and the thread cap with or without torch loaded."""

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

SCRIPT = """
import sys
from avatar.logs import stage_logging
with stage_logging(sys.argv[1], "demo", threads=1) as log:
    assert "torch" not in sys.modules  # a stage without torch does not import it
    log.info("hello")
    import torch
    print(torch.get_num_threads())
"""


def test_stage_without_torch_caps_a_later_torch_import(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    env["PYTHONPATH"] = str(REPO)
    res = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path / "demo.log")], capture_output=True,
                         text=True, env=env, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["1"]  # not one thread per core
    text = (tmp_path / "demo.log").read_text()
    assert "demo: start" in text and "hello" in text
