"""Tests of hoprep.seeding: generators depend on (seed, key) only, in any process."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys

import numpy as np
import pytest

from hoprep.seeding import rng_for, seed_for


def test_same_seed_and_key_give_same_stream():
    a = rng_for(7, "obman/test/0001/hand").normal(size=100)
    b = rng_for(7, "obman/test/0001/hand").normal(size=100)
    np.testing.assert_array_equal(a, b)


def test_different_seed_or_key_give_different_streams():
    base = rng_for(7, "a").random(20)
    assert not np.allclose(base, rng_for(8, "a").random(20))
    assert not np.allclose(base, rng_for(7, "b").random(20))
    # concatenation of seed and key must not collide
    assert seed_for(1, "2x") != seed_for(12, "x")


def test_seed_is_sha256_of_seed_and_key():
    digest = hashlib.sha256("3\x1fkey".encode()).digest()
    assert seed_for(3, "key") == int.from_bytes(digest[:16], "little")
    assert 0 <= seed_for(-5, "") < 2**128


def test_stream_is_identical_in_another_process_with_another_hash_seed():
    code = ("from hoprep.seeding import rng_for; "
            "print(repr(rng_for(11, 'dexycb/s0/42').random(4).tolist()))")
    env = dict(os.environ, PYTHONHASHSEED="12345")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True).stdout.strip()
    assert out == repr(rng_for(11, "dexycb/s0/42").random(4).tolist())


@pytest.mark.parametrize("seed, key", [(1.5, "a"), ("1", "a"), (True, "a"), (1, 2)])
def test_bad_arguments_are_rejected(seed, key):
    with pytest.raises(TypeError):
        rng_for(seed, key)
