"""An onnxruntime session with a checked signature and file provenance.

A label adapter states what it feeds and what it reads back as roles, each a TensorSpec
(rank, allowed sizes of dimension 1, dtypes). OnnxModel binds every role to one of the
model's tensors and refuses a model that does not fit, naming both signatures.

Binding, per role in the order given:
1. a tensor whose name is the role or one of `spec.names`;
2. else the unbound tensors that satisfy the spec: inputs take the first (declaration order),
   outputs the first or the last (`spec.pick`, e.g. the final iteration of an iterative flow net);
3. an optional role with no candidate stays unbound (`model.has(role)` is False).
Every model input must be bound (the adapter cannot feed anything else); extra outputs are ignored.
"""

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

_ORT_DTYPES = {
    "tensor(float)": "float32",
    "tensor(float16)": "float16",
    "tensor(double)": "float64",
    "tensor(int64)": "int64",
    "tensor(int32)": "int32",
    "tensor(uint8)": "uint8",
    "tensor(bool)": "bool",
}


class SignatureError(ValueError):
    """An ONNX model's inputs or outputs do not match what its adapter expects."""


@dataclass(frozen=True)
class TensorSpec:
    """What a role needs: rank, allowed sizes of dimension 1 (None = any), dtypes."""

    rank: int
    channels: tuple[int, ...] | None = None
    dtypes: tuple[str, ...] = ("float32", "float16")
    optional: bool = False
    names: tuple[str, ...] = ()  # alias names tried before shape matching
    pick: str = "first"  # "first" | "last" among shape-matching candidates

    def describe(self) -> str:
        dims = ["B"] + ["?"] * (self.rank - 1)
        if self.channels is not None and self.rank >= 2:
            dims[1] = "|".join(str(c) for c in self.channels)
        opt = " (optional)" if self.optional else ""
        return f"rank {self.rank} [{','.join(dims)}] {'/'.join(self.dtypes)}{opt}"


def as_spec(value) -> TensorSpec:
    """TensorSpec, or a (rank, channels) tuple where channels is an int, a tuple or None."""
    if isinstance(value, TensorSpec):
        return value
    rank, channels = value
    if isinstance(channels, int):
        channels = (channels,)
    return TensorSpec(int(rank), None if channels is None else tuple(channels))


@dataclass(frozen=True)
class TensorInfo:
    """One tensor of the model: name, shape (int for static dims, str/None for dynamic), dtype."""

    name: str
    shape: tuple
    dtype: str

    def describe(self) -> str:
        dims = ",".join(str(d) if isinstance(d, int) else (d or "?") for d in self.shape)
        return f"{self.name}: [{dims}] {self.dtype}"

    def mismatch(self, spec: TensorSpec) -> str | None:
        """Why this tensor cannot serve `spec`, or None when it can."""
        if len(self.shape) != spec.rank:
            return f"rank {len(self.shape)}, expected {spec.rank}"
        if spec.channels is not None and isinstance(self.shape[1], int) and self.shape[1] not in spec.channels:
            return f"dimension 1 is {self.shape[1]}, expected {'|'.join(map(str, spec.channels))}"
        if self.dtype not in spec.dtypes:
            return f"dtype {self.dtype}, expected {'/'.join(spec.dtypes)}"
        return None


def _infos(nodes) -> list[TensorInfo]:
    return [TensorInfo(n.name, tuple(n.shape), _ORT_DTYPES.get(n.type, n.type)) for n in nodes]


def sha256_file(path: str | os.PathLike, block: int = 1 << 20) -> str:
    """Hex sha256 of a file, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(block):
            h.update(chunk)
    return h.hexdigest()


def default_providers() -> list[str]:
    """CUDAExecutionProvider when this onnxruntime build has it, always CPU as the fallback."""
    import onnxruntime as ort  # here: the classical label path never loads it (~1 s per stage start)

    have = ort.get_available_providers()
    return (["CUDAExecutionProvider"] if "CUDAExecutionProvider" in have else []) + ["CPUExecutionProvider"]


def _bind(kind: str, tensors: list[TensorInfo], expected: dict[str, TensorSpec]) -> tuple[dict, list[str]]:
    """Map role -> tensor name; also return the problems found (empty when it fits)."""
    bound: dict[str, str] = {}
    used: set[str] = set()
    by_name = {t.name: t for t in tensors}
    problems = []
    for role, spec in expected.items():  # pass 1: names
        for name in (role, *spec.names):
            if name in by_name and name not in used:
                why = by_name[name].mismatch(spec)
                if why:
                    problems.append(f"{kind} {name!r} (role {role!r}): {why}")
                bound[role] = name
                used.add(name)
                break
    for role, spec in expected.items():  # pass 2: shape matching
        if role in bound:
            continue
        cands = [t for t in tensors if t.name not in used and t.mismatch(spec) is None]
        if cands:
            t = cands[-1] if spec.pick == "last" else cands[0]
            bound[role] = t.name
            used.add(t.name)
        elif not spec.optional:
            problems.append(f"no {kind} fits role {role!r} ({spec.describe()})")
    if kind == "input":
        extra = [t.name for t in tensors if t.name not in used]
        if extra:
            problems.append(f"model inputs {extra} are not fed by this adapter")
    return bound, problems


class OnnxModel:
    """An onnxruntime session whose inputs and outputs are checked against expected roles.

    expected_inputs / expected_outputs: role -> TensorSpec or (rank, channels).
    Raises FileNotFoundError for a missing file and SignatureError (naming the expected and the
    actual signature) for a model that does not fit.
    """

    def __init__(self, path, expected_inputs: dict, expected_outputs: dict, what: str = "model", providers=None):
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"{what}: ONNX file {self.path} does not exist")
        self.what = what
        self.sha256 = sha256_file(self.path)
        import onnxruntime as ort

        try:
            self.session = ort.InferenceSession(str(self.path), providers=providers or default_providers())
        except Exception as err:  # onnxruntime raises its own exception types
            raise SignatureError(f"{what}: {self.path} is not a loadable ONNX model ({err})") from err
        self.inputs = _infos(self.session.get_inputs())
        self.outputs = _infos(self.session.get_outputs())
        self.expected_inputs = {k: as_spec(v) for k, v in expected_inputs.items()}
        self.expected_outputs = {k: as_spec(v) for k, v in expected_outputs.items()}
        self.input_names, p_in = _bind("input", self.inputs, self.expected_inputs)
        self.output_names, p_out = _bind("output", self.outputs, self.expected_outputs)
        if p_in or p_out:
            raise SignatureError(self._signature_text(p_in + p_out))
        self._info = {t.name: t for t in self.inputs + self.outputs}

    def _signature_text(self, problems: list[str]) -> str:
        exp_in = "; ".join(f"{r}: {s.describe()}" for r, s in self.expected_inputs.items())
        exp_out = "; ".join(f"{r}: {s.describe()}" for r, s in self.expected_outputs.items())
        act_in = "; ".join(t.describe() for t in self.inputs)
        act_out = "; ".join(t.describe() for t in self.outputs)
        return (
            f"{self.what}: {self.path.name} does not match the expected signature\n"
            f"  expected inputs:  {exp_in}\n  expected outputs: {exp_out}\n"
            f"  actual inputs:    {act_in}\n  actual outputs:   {act_out}\n"
            f"  problems: {'; '.join(problems)}"
        )

    def has(self, role: str) -> bool:
        """Whether an (optional) input or output role is bound to a model tensor."""
        return role in self.input_names or role in self.output_names

    def input_shape(self, role: str) -> tuple:
        """Declared shape of an input role (ints for static dims, str/None for dynamic ones)."""
        return self._info[self.input_names[role]].shape

    @property
    def static_batch(self) -> int | None:
        """The batch size every input declares statically, or None when it is dynamic."""
        dims = {self._info[n].shape[0] for n in self.input_names.values()}
        if len(dims) == 1 and isinstance(d := dims.pop(), int):
            return d
        return None

    def provenance(self) -> dict:
        return {
            "method": f"onnx:{self.path.name}",
            "kind": "model",
            "file": str(self.path),
            "sha256": self.sha256,
            "inputs": [t.describe() for t in self.inputs],
            "outputs": [t.describe() for t in self.outputs],
            "providers": self.session.get_providers(),
        }

    def run(self, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """One session call. feeds: role -> array (cast to the model's dtype); returns role -> float32."""
        missing = [r for r in self.input_names if r not in feeds]
        if missing:
            raise ValueError(f"{self.what}: no data given for inputs {missing}")
        ort_feeds = {}
        for role, name in self.input_names.items():
            ort_feeds[name] = np.ascontiguousarray(feeds[role], dtype=self._info[name].dtype)
        roles = list(self.output_names)
        outs = self.session.run([self.output_names[r] for r in roles], ort_feeds)
        return {r: np.asarray(o, dtype=np.float32) for r, o in zip(roles, outs)}

    def run_batched(self, feeds: dict[str, np.ndarray], batch_size: int = 1) -> dict[str, np.ndarray]:
        """Run over axis 0 of every feed in chunks (a static model batch overrides batch_size;
        the last chunk is padded by repeating its last item and the padding dropped)."""
        n = {int(np.shape(v)[0]) for v in feeds.values()}
        if len(n) != 1:
            raise ValueError(f"{self.what}: feeds have different batch sizes {sorted(n)}")
        n = n.pop()
        step = self.static_batch or max(1, int(batch_size))
        parts: dict[str, list] = {r: [] for r in self.output_names}
        for a in range(0, n, step):
            chunk = {r: np.asarray(v[a : a + step]) for r, v in feeds.items()}
            k = next(iter(chunk.values())).shape[0]
            if self.static_batch and k < step:
                chunk = {r: np.concatenate([v, np.repeat(v[-1:], step - k, 0)]) for r, v in chunk.items()}
            for r, o in self.run(chunk).items():
                parts[r].append(o[:k])
        return {r: np.concatenate(p) for r, p in parts.items()}

