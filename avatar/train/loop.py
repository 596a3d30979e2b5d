"""The training loop of the optimisation stages: seeded draws, learning-rate schedules, the finite-loss
check, the progress bar, loss curves, and checkpoints that resume.

A stage builds its modules and optimisers, then hands the loop a `Steps`:

    loop = Loop("fit_canonical", cfg, outputs["checkpoint"], {"frames": frames_path, ...})
    state = loop.resume()        # the stage's checkpoint entries, or None: start fresh
    if state is not None:
        model.load_state_dict(state["model"])
    loop.run(steps)              # steps: a Steps subclass (terms, optimisers, save, ...)
    ...                          # the stage writes its artifacts; loop.final_loss goes in its report
    loop.finish(outputs["curves_csv"], outputs["curves_png"])   # curves written, checkpoint removed

cfg is the stage's settings dataclass: iterations, log_every, checkpoint_every (and lr_schedule where
Steps.rates is given); the checkpoint's fingerprint holds the inputs' content and the settings.
Iteration `it` of [start, cfg.iterations):

    1. with Steps.rates: every optimiser group's base rate times lr_factor(cfg.lr_schedule, it, iterations)
    2. loss = the sum of steps.terms(it), in their order; a non-finite loss raises FloatingPointError
    3. every optimiser's zero_grad, loss.backward(), steps.update(it)
    4. at it % log_every == 0 and at the last step: a curve row {iteration, total, terms..., steps.row()...}
    5. at (it + 1) % checkpoint_every == 0 before the last step: the checkpoint
       {"iteration": it + 1, "curves": rows, **steps.save()}

Everything a step draws comes from (seed, iteration) alone (`step_rng`), and the rates are a function
of the iteration, so a resumed run repeats an uninterrupted one.
"""

import dataclasses
import os
import time

import numpy as np
import pandas as pd
import torch
from tqdm import tqdm

from avatar.io.atomic import atomic_path
from avatar.train.checkpoint import Checkpoint, fingerprint
from avatar.train.schedule import lr_factor


def step_rng(seed: int, iteration: int, *stream: int) -> np.random.Generator:
    """The generator of one step's draws: default_rng([seed, iteration, *stream]); streams keep draws apart."""
    return np.random.default_rng([seed, iteration, *stream])


def draw(count: int, size: int, seed: int, iteration: int) -> np.ndarray:
    """min(size, count) distinct indices into `count` items, drawn from (seed, iteration) alone -> [k] int64."""
    return step_rng(seed, iteration).choice(count, size=min(size, count), replace=False)


def set_rates(optimisers: list, rates: list[tuple[float, ...]], schedule: str, iteration: int,
              iterations: int) -> None:
    """Each optimiser's param groups at their base rates `rates` (one tuple per optimiser, one rate per
    group; zip order, so extra entries are ignored) times lr_factor(schedule, iteration, iterations)."""
    f = lr_factor(schedule, iteration, iterations)
    for o, base in zip(optimisers, rates):
        for group, lr in zip(o.param_groups, base):
            group["lr"] = lr * f


def check_finite(name: str, loss: torch.Tensor, iteration: int | None = None, terms: dict | None = None) -> None:
    """Raise FloatingPointError naming the stage, the iteration and the terms when `loss` is not finite."""
    if not torch.isfinite(loss):
        where = "" if iteration is None else f" at iteration {iteration}"
        parts = "" if terms is None else f": { {k: v.item() for k, v in terms.items()} }"
        raise FloatingPointError(f"{name}: loss became {loss.item()}{where}{parts}")


def progress(desc: str | None, total: int, start: int = 0) -> tqdm:
    """A progress bar over the steps [start, total): iterate it, or call .update(1) per step. desc None hides it."""
    return tqdm(range(start, total), desc=desc, initial=start, total=total, disable=desc is None)


def write_curves(rows: list[dict], csv_path: str | os.PathLike, png_path: str | os.PathLike, title: str) -> None:
    """Loss curves next to a stage's artifacts: rows (one dict per logged iteration, "iteration" and loss
    terms) as a CSV and a PNG plot (log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    df = pd.DataFrame(rows)
    with atomic_path(csv_path) as tmp:
        df.to_csv(tmp, index=False, float_format="%.6g")
    terms = [c for c in df.columns if c != "iteration"]
    fig, ax = plt.subplots(figsize=(7, 4), dpi=100)
    fig.subplots_adjust(left=0.11, right=0.97, bottom=0.12, top=0.92)  # fixed margins: tight_layout costs ~1 s
    for term in terms:
        values = df[term].clip(lower=1e-12)
        ax.plot(df["iteration"], values, label=term)
    ax.set_yscale("log")
    ax.set_xlabel("iteration")
    ax.set_ylabel("loss")
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    with atomic_path(png_path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


class Steps:
    """What a stage gives the loop: its optimisers and one step's loss. Subclasses set `optimisers` and
    define `terms` and `save`; the others have defaults."""

    optimisers: list
    """Zeroed before each backward; stepped by `update`."""
    rates: list[tuple[float, ...]] | None = None
    """Base learning rate of each optimiser's param groups, scheduled by cfg.lr_schedule; None leaves the rates."""
    show: dict[str, str] = {}
    """Curve columns shown on the progress bar after the loss: {column: format spec}."""

    def terms(self, iteration: int) -> dict[str, torch.Tensor]:
        """The step's weighted loss terms (scalar tensors); the loss is their sum, in this order."""
        raise NotImplementedError

    def update(self, iteration: int) -> None:
        """After backward: step the optimisers (by default every one, in order)."""
        for o in self.optimisers:
            o.step()

    def save(self) -> dict:
        """The stage's checkpoint entries besides "iteration" and "curves" (what `Loop.resume` gives back)."""
        raise NotImplementedError

    def row(self) -> dict:
        """Extra curve columns of a logged step, read after its update."""
        return {}


class Loop:
    """The iterations of one stage: resume, run, finish (module docstring)."""

    def __init__(self, name: str, cfg, checkpoint: str | os.PathLike, inputs: dict, settings: dict | None = None):
        """name: the stage (progress bar, logs, errors); cfg: its settings dataclass; checkpoint: the .pt path;
        inputs: {name: path} the stage reads; settings: the fingerprint's settings (default: all of cfg)."""
        self.name, self.cfg = name, cfg
        settings = dataclasses.asdict(cfg) if settings is None else settings
        self.checkpoint = Checkpoint(checkpoint, fingerprint(inputs, settings), stage=name)
        self.start, self.curves, self.seconds = 0, [], 0.0

    def resume(self) -> dict | None:
        """The saved state when the checkpoint matches (the loop then starts at its iteration), else None."""
        state = self.checkpoint.load()
        if state is not None:
            self.start, self.curves = state["iteration"], state["curves"]
        return state

    def run(self, steps: Steps) -> None:
        """Iterations start .. cfg.iterations - 1 (module docstring); `seconds` is their wall time."""
        cfg, t0 = self.cfg, time.perf_counter()
        bar = progress(self.name, cfg.iterations, self.start)
        for it in bar:
            if steps.rates is not None:
                set_rates(steps.optimisers, steps.rates, cfg.lr_schedule, it, cfg.iterations)
            terms = steps.terms(it)
            loss = sum(terms.values())
            check_finite(self.name, loss, it, terms)
            for o in steps.optimisers:
                o.zero_grad()
            loss.backward()
            steps.update(it)
            if it % cfg.log_every == 0 or it == cfg.iterations - 1:
                row = {"iteration": it, "total": loss.item(), **{k: v.item() for k, v in terms.items()}, **steps.row()}
                self.curves.append(row)
                bar.set_postfix({"loss": f"{row['total']:.4f}", **{k: format(row[k], f) for k, f in steps.show.items()}})
            if (it + 1) % cfg.checkpoint_every == 0 and it + 1 < cfg.iterations:
                self.checkpoint.save({"iteration": it + 1, "curves": self.curves, **steps.save()})
        self.seconds = time.perf_counter() - t0

    @property
    def seconds_per_step(self) -> float:
        """Wall time per step this run took (the resumed steps only)."""
        return self.seconds / max(self.cfg.iterations - self.start, 1)

    @property
    def final_loss(self) -> dict | None:
        """The last curve row, or None when nothing was logged."""
        return self.curves[-1] if self.curves else None

    def finish(self, curves_csv=None, curves_png=None, title: str | None = None) -> None:
        """Write the curves (when paths are given; title defaults to the stage's name) and remove the checkpoint."""
        if curves_csv is not None:
            write_curves(self.curves, curves_csv, curves_png, self.name if title is None else title)
        self.checkpoint.clear()
