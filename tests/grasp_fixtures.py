"""Fixtures the grasp tests share: a private cache of prepared meshes per module, and one cell."""

from __future__ import annotations

import pytest

from grasp import cell as cl


@pytest.fixture(scope="module", autouse=True)
def _cache(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SYNTHGEN_CACHE", str(tmp_path_factory.mktemp("cache")))
        yield


@pytest.fixture(scope="module")
def cell():
    c = cl.Cell()
    yield c
    c.close()
