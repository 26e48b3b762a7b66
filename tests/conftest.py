"""Shared fixtures: small synthetic datasets in the ObMan and DexYCB layouts.

They are generated once per test session (the generator is deterministic), so every test
module that needs real-layout data reads the same files.
"""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def mano_root(tmp_path_factory):
    """A directory holding the stand-in MANO_RIGHT.pkl / MANO_LEFT.pkl."""
    from hoprep.mano.standin import write_standin

    root = tmp_path_factory.mktemp("mano")
    write_standin(root)
    return root


@pytest.fixture(scope="session")
def synth_obman(tmp_path_factory, mano_root):
    """A small synthetic ObMan-layout root (train/val/test), 12 pairs in all."""
    return obman_root(tmp_path_factory, mano_root, "obman", 12)


def obman_root(tmp_path_factory, mano_root, name: str, num: int):
    """Generate a synthetic ObMan-layout root of ``num`` pairs (seed 0) in a new directory."""
    from hoprep.synth.obman import generate

    root = tmp_path_factory.mktemp(name)
    generate(root, num=num, seed=0, workers=1, mano_root=mano_root)
    return root


@pytest.fixture(scope="session")
def synth_dexycb(tmp_path_factory, mano_root):
    """A small synthetic DexYCB-layout root: 3 subjects x 5 sequences x 2 cameras."""
    from hoprep.synth.dexycb import generate

    root = tmp_path_factory.mktemp("dexycb")
    generate(root, seed=0, num_subjects=3, num_sequences=5, num_serials=2, num_frames=10,
             workers=1, mano_root=mano_root)
    return root
