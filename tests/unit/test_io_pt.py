"""`.pt` files (avatar.io.pt): byte-identical writes of equal state, the content digest, readable load errors."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from avatar.io.pt import PtError, pt_digest, read_pt, write_pt
from tests.helpers.states import model_state

REPO = Path(__file__).resolve().parents[2]


def test_equal_state_gives_byte_identical_files_whatever_the_path_or_process(tmp_path):
    """write_pt names the archive's records `archive/` whatever the target (torch.save to a path names them
    after the path): the same state gives the same bytes at two paths and from another process."""
    a, b = tmp_path / "a" / "model.pt", tmp_path / "b" / "other.pt"
    write_pt(a, model_state())
    write_pt(b, model_state())
    assert a.read_bytes() == b.read_bytes()
    script = ("from tests.helpers.states import model_state; from avatar.io.pt import write_pt; "
              f"write_pt({str(tmp_path / 'c.pt')!r}, model_state())")
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=REPO,
                         env=dict(os.environ, PYTHONPATH=str(REPO)))
    assert res.returncode == 0, res.stderr[-3000:]
    assert (tmp_path / "c.pt").read_bytes() == a.read_bytes()
    torch.save(model_state(), tmp_path / "plain.pt")  # what the writers did before: the path is in the archive
    assert (tmp_path / "plain.pt").read_bytes() != a.read_bytes()
    back = read_pt(a)
    assert torch.equal(back["state_dict"]["w"], model_state()["state_dict"]["w"]) and back["meta"]["seed"] == (0, 1)
    assert not list(tmp_path.rglob(".tmp-*"))


def test_digest_follows_content_not_layout():
    """Key order does not count; a tensor's value, dtype or shape, a plain value, a key, list against tuple do."""
    state = model_state()
    d = pt_digest(state)
    state["state_dict"] = dict(reversed(list(state["state_dict"].items())))
    assert pt_digest(state) == d
    changes = {
        "value": lambda s: s["state_dict"]["w"].view(-1)[5].add_(1e-6),
        "dtype": lambda s: s["state_dict"].update(n=s["state_dict"]["n"].int()),
        "shape": lambda s: s["state_dict"].update(w=s["state_dict"]["w"].reshape(3, 4)),
        "plain value": lambda s: s["meta"].update(lr=0.02),
        "int key": lambda s: s["opt"]["state"].update({1: s["opt"]["state"].pop(0)}),
        "tuple to list": lambda s: s["meta"].update(seed=[0, 1]),
    }
    for name, change in changes.items():
        state = model_state()
        change(state)
        assert pt_digest(state) != d, name
    with pytest.raises(TypeError, match="cannot digest a object"):
        pt_digest({"x": object()})


class Evil:
    def __reduce__(self):
        return (print, ("unpickled!",))


def test_unreadable_files_name_the_file_in_one_plain_sentence(tmp_path):
    """A pickled object, junk bytes, an empty or truncated file: PtError naming the file, with no ANSI escape
    codes and none of torch's advice to load with weights_only=False; a missing file stays FileNotFoundError."""
    torch.save({"x": Evil()}, tmp_path / "evil.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a torch file")
    (tmp_path / "empty.pt").write_bytes(b"")
    write_pt(tmp_path / "good.pt", model_state())
    (tmp_path / "cut.pt").write_bytes((tmp_path / "good.pt").read_bytes()[:100])
    expected = {
        "evil.pt": "refused by weights_only: Unsupported global: GLOBAL print was not an allowed global by default.",
        "junk.pt": "",  # torch's legacy reader: the error depends on the bytes
        "empty.pt": "not a torch file (EOFError)",
        "cut.pt": "failed finding central directory.",
    }
    for name, reason in expected.items():
        with pytest.raises(PtError) as info:
            read_pt(tmp_path / name)
        msg = str(info.value)
        assert msg.startswith(f"{tmp_path / name}: cannot load with torch.load(weights_only=True) ("), msg
        assert reason in info.value.reason, msg
        assert "\x1b" not in msg and "weights_only` set to `False`" not in msg and len(msg) < 300 + len(str(tmp_path)), msg
    with pytest.raises(FileNotFoundError):
        read_pt(tmp_path / "missing.pt")
