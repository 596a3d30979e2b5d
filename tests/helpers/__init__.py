"""Builders shared by test files (meshes, frames, bodies, tiny ONNX models, a .pt state, the Snakemake runner).

Test files import them from here (`from tests.helpers.meshes import icosphere`), never from another test
file; pytest fixtures go in the conftest.py of the folder whose tests use them.
"""
