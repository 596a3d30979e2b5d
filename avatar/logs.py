"""Readable logs for pipeline stages: one file per rule, timestamps, progress bars included."""

import contextlib
import gc
import logging
import os
import sys
import time
from pathlib import Path

FORMAT = "%(asctime)s %(levelname)-7s %(name)s: %(message)s"


@contextlib.contextmanager
def stage_logging(log_path: str | Path, stage: str, threads: int | None = None):
    """Send logging, warnings and stderr (tqdm) of one stage to `log_path`.

    `threads` (the rule's Snakemake threads) caps torch's CPU threads so parallel jobs do not
    oversubscribe the cores. Errors are logged with their traceback before they propagate.
    """
    if threads:
        n = max(1, int(threads))
        if "torch" in sys.modules:
            sys.modules["torch"].set_num_threads(n)
        else:  # a stage without torch does not pay its import (~2 s); a later import reads these
            os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = str(n)
    if "torch" in sys.modules:  # a stage process never compiles: spare it torch._dynamo's import (~3 s)
        from avatar.eager_optim import eager_optimizers

        eager_optimizers()
    log_path = Path(log_path)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "w", buffering=1) as stream:
        handler = logging.StreamHandler(stream)
        handler.setFormatter(logging.Formatter(FORMAT, "%H:%M:%S"))
        root = logging.getLogger()
        old_level, old_stderr = root.level, sys.stderr
        root.addHandler(handler)
        root.setLevel(logging.INFO)
        logging.captureWarnings(True)
        sys.stderr = stream
        log = logging.getLogger(stage)
        start = time.perf_counter()
        log.info("start")
        try:
            yield log
        except BaseException:
            log.exception("failed after %.1f s", time.perf_counter() - start)
            raise
        else:
            log.info("done in %.1f s", time.perf_counter() - start)
        finally:
            # Free reference cycles now: cholespy factors left to interpreter exit make nanobind
            # print alarming (harmless) "leaked instance" reports on the console.
            gc.collect()
            sys.stderr = old_stderr
            logging.captureWarnings(False)
            root.removeHandler(handler)
            root.setLevel(old_level)
