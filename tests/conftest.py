"""Shared test set-up: a Warp kernel cache in the repo, the device list of the kernel tests,
and optional extras (``tests/extras.py``) skipped cleanly when missing."""
import os
import pathlib

os.environ.setdefault("WARP_CACHE_PATH", str(pathlib.Path(__file__).resolve().parents[1] / ".warp-cache"))

import pytest  # noqa: E402
import warp as wp  # noqa: E402
from extras import missing  # noqa: E402

from kernels.interop import init  # noqa: E402
from pipeline.io.errors import MissingExtraError  # noqa: E402

init()

#: torch device strings every kernel test runs on.
DEVICES = ["cpu"] + (["cuda"] if wp.is_cuda_available() else [])


@pytest.fixture(scope="session")
def devices():
    return list(DEVICES)


def pytest_generate_tests(metafunc):
    """Parametrise any test taking a ``device`` argument over :data:`DEVICES`."""
    if "device" in metafunc.fixturenames:
        metafunc.parametrize("device", DEVICES)


@pytest.hookimpl(wrapper=True)
def pytest_pyfunc_call(pyfuncitem):
    """A test that reaches a missing optional extra through the project's code
    (``MissingExtraError``, e.g. writing ``.usda`` without ``usd-core``) is skipped with
    the install hint, or fails under ``HDHAIR_REQUIRE_EXTRAS=1``."""
    try:
        return (yield)
    except MissingExtraError as exc:
        missing(f"optional extra missing: {exc}")
