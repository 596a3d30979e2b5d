"""torch.optim without torch.compile's import: seconds less start-up in every stage process that optimises.

torch.optim wraps Optimizer.add_param_group / zero_grad / state_dict / load_state_dict and the functional
Adam in `torch._disable_dynamo`, and every built-in step in `_use_grad_for_differentiable`, which calls
`torch._dynamo.graph_break()`. Both import torch._dynamo (sympy, torch.distributed, inductor's config:
slower than `import torch` itself) on first use, i.e. when the first optimizer is built. Outside
torch.compile both wrappers only call the function (graph_break is a no-op in eager mode; the disable
context has no compiled frame to disable), so `eager_optimizers()` makes them call it directly: the
same arithmetic, bit for bit (tests/unit/test_eager_optim.py). For stage processes, which never compile; any
wrapper that is not the one of the torch version this was written for (2.13) is left as it is, so a
newer torch only costs the import again.
"""

import functools
import sys

import torch
from torch.optim import Optimizer

# the Optimizer methods torch wraps in torch._disable_dynamo
_DISABLED = ("add_param_group", "zero_grad", "state_dict", "load_state_dict")
_CLASSES = (torch.optim.Adam,)  # the optimizers the stages build


def _probe_step(self):
    """A step as torch.optim decorates it, to recognise that wrapper's code."""


def _wrapper_codes():
    """The code objects of torch 2.13's two wrappers (None, None where this torch has other ones)."""
    try:
        from torch.optim.optimizer import _use_grad_for_differentiable

        return _use_grad_for_differentiable(_probe_step).__code__, torch._disable_dynamo(_probe_step).__code__
    except (ImportError, AttributeError, TypeError):
        return None, None


_USE_GRAD, _DISABLE = _wrapper_codes()


def _seed_disabled(wrapper) -> None:
    """Make a torch._disable_dynamo wrapper call its function directly: it caches the disabled function
    as the attribute `__dynamo_disable` of the function and imports torch._dynamo only to build it."""
    fn = getattr(wrapper, "__wrapped__", None)
    if fn is not None and _DISABLE is not None and getattr(wrapper, "__code__", None) is _DISABLE:
        setattr(fn, "__dynamo_disable", fn)


def _eager_step(step):
    """`_use_grad_for_differentiable`'s grad mode without its graph breaks; step: the undecorated step."""

    @functools.wraps(step)
    def eager(self, *args, **kwargs):
        with torch.set_grad_enabled(self.defaults["differentiable"]):
            return step(self, *args, **kwargs)

    eager.eager = True
    return eager


def eager_optimizers() -> None:
    """Patch torch.optim (this process) so building and stepping Adam never imports torch._dynamo. Idempotent."""
    for name in _DISABLED:
        _seed_disabled(getattr(Optimizer, name))
    for cls in _CLASSES:
        functional = getattr(sys.modules[cls.__module__], cls.__name__.lower(), None)  # torch.optim.adam.adam
        if functional is not None:
            _seed_disabled(_closure(functional).get("disabled_func"))
        step = cls.__dict__["step"]
        hooked = getattr(step, "hooked", False)  # Optimizer.__init__ wraps the class's step for profiling once
        inner = step.__wrapped__ if hooked else step
        if _USE_GRAD is None or getattr(inner, "__code__", None) is not _USE_GRAD:
            continue
        eager = _eager_step(inner.__wrapped__)
        if hooked:
            cls.step = Optimizer.profile_hook_step(eager)
            cls.step.hooked = True
        else:
            cls.step = eager


def _closure(fn) -> dict:
    """A function's free variables by name (`_disable_dynamo_if_unsupported` keeps its disabled function there)."""
    code = getattr(fn, "__code__", None)
    return dict(zip(code.co_freevars, (c.cell_contents for c in fn.__closure__ or ()))) if code else {}
