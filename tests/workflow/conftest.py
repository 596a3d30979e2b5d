"""Fixtures of the workflow tests (dry runs, DAGs and end-to-end runs of the Snakefile in a subprocess)."""

import shutil

import pytest

from tests.helpers.workflow import REPO


@pytest.fixture
def workdir(tmp_path):
    """A fresh working directory with the repository's config (the Snakefile reads config/)."""
    shutil.copytree(REPO / "config", tmp_path / "config")
    return tmp_path
