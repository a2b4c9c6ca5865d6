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


def test_force_kernel_launch_bounds_follow_the_environment():
    """DEM_WARP_FORCE_BLOCKS=N asks CUDA for N resident blocks of 256 (__launch_bounds__(256, N)) on the force
    kernel, for timing it on a card (benchmarks/gpu_session.sh bounds); unset or 0, no bounds.  A bad value is
    an error naming the variable.  (Each case in a fresh interpreter: the option is read at import.)"""
    import subprocess
    import sys
    code = ("import warp as wp; wp.config.quiet = True; import dem_warp.kernels.forces as F; "
            "print(F.force_kernel_for(0, False, True, True).options.get('launch_bounds'))")
    for value, expected in (("2", "(256, 2)"), ("0", "None"), (None, "None")):
        env = {k: v for k, v in __import__("os").environ.items() if k != "DEM_WARP_FORCE_BLOCKS"}
        if value is not None:
            env["DEM_WARP_FORCE_BLOCKS"] = value
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
        assert out.stdout.strip().splitlines()[-1] == expected, (value, out.stdout)
    env = dict(__import__("os").environ, DEM_WARP_FORCE_BLOCKS="two")
    bad = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert bad.returncode != 0 and "DEM_WARP_FORCE_BLOCKS" in bad.stderr
