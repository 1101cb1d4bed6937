"""Shared fixtures for the kernel tests: device list and a Warp kernel cache in the repo."""
import os
import pathlib

os.environ.setdefault("WARP_CACHE_PATH", str(pathlib.Path(__file__).resolve().parents[1] / ".warp-cache"))

import pytest  # noqa: E402
import warp as wp  # noqa: E402

from kernels.interop import init  # noqa: E402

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
