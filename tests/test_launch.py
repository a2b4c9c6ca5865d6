"""Named-argument launches (dem_warp.kernels.launch): every kernel parameter by name, none missing, none extra."""
import numpy as np
import pytest
import warp as wp

from dem_warp import kernels as K


@wp.kernel(enable_backward=False)
def _axpy(a: float, x: wp.array(dtype=float), y: wp.array(dtype=float)):
    i = wp.tid()
    y[i] = a * x[i] + y[i]


def test_launch_orders_arguments_by_name(device):
    """y = a x + y whatever the order of the keywords: arguments travel by name, not by position."""
    x = wp.array(np.arange(4, dtype=np.float32), device=device)
    y = wp.ones(4, dtype=float, device=device)
    K.launch(_axpy, 4, device, y=y, x=x, a=2.0)
    np.testing.assert_array_equal(y.numpy(), 2 * np.arange(4) + 1)


def test_launch_refuses_missing_and_unknown_arguments(device):
    x = wp.zeros(4, dtype=float, device=device)
    with pytest.raises(TypeError, match=r"missing arguments \['y'\]"):
        K.launch(_axpy, 4, device, a=1.0, x=x)
    with pytest.raises(TypeError, match=r"unknown arguments \['z'\]"):
        K.launch(_axpy, 4, device, a=1.0, x=x, y=x, z=x)
