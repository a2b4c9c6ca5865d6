import numpy as np
import pytest
import warp as wp

import dem_warp  # noqa: F401  (sets warp quiet)

wp.init()


def test_devices():
    """'cpu' always; 'cuda:0' when a CUDA device is present (Newton's get_test_devices)."""
    devs = ["cpu"]
    if wp.is_cuda_available():
        devs.append("cuda:0")
    return devs


@pytest.fixture(params=test_devices())
def device(request):
    return request.param


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


# float32 kernels: relative resolution of one number
F32_EPS = float(np.finfo(np.float32).eps)


@pytest.fixture(scope="module")
def tiny_prepared(tmp_path_factory):
    """The tiny scene (tests/scenes.py) prepared once per module: (tmp, cfg, path)."""
    from dem_warp.factory import prepare
    from scenes import tiny
    tmp = tmp_path_factory.mktemp("tiny")
    cfg = tiny(tmp)
    path = prepare(cfg, "cpu", progress=False, log=lambda m: None)
    return tmp, cfg, path
