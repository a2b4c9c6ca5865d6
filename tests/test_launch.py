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


@wp.struct
class _Scaled:
    x: wp.array(dtype=float)
    k: float


@wp.kernel(enable_backward=False)
def _axpy_struct(a: float, p: _Scaled, y: wp.array(dtype=float)):
    i = wp.tid()
    y[i] = a * p.x[i] * p.k + y[i]


def test_replays_run_a_recorded_launch_as_the_launch_itself(device):
    """kernels.replays (the threaded step's packed replays): a recorded launch of a kernel with a scalar, a
    struct and an array, replayed twice, gives what ``cmd.launch()`` and two eager launches give, y = 1 + 2 a k x
    -- arrays by their memory (x written after the recording and the packing is read); a struct's fields as
    they were when replays packed them (k changed after it is not seen)."""
    x = wp.array(np.arange(4, dtype=np.float32), device=device)
    p = _Scaled()
    p.x, p.k = x, 3.0
    ys = [wp.ones(4, dtype=float, device=device) for _ in range(3)]
    with K.recording() as cmds:
        K.launch(_axpy_struct, 4, device, a=2.0, p=p, y=ys[0])
    with K.recording() as plain:
        K.launch(_axpy_struct, 4, device, a=2.0, p=p, y=ys[1])
    replay = K.replays(cmds)
    assert len(cmds) == 1 and len(replay) == 1
    x.assign(np.arange(4, dtype=np.float32) + 1.0)  # the array's memory: seen
    for _ in range(2):
        replay[0]()
        plain[0].launch()
        K.launch(_axpy_struct, 4, device, a=2.0, p=p, y=ys[2])
    for y in ys[:2]:
        np.testing.assert_array_equal(y.numpy(), ys[2].numpy())
    expected = 1.0 + 2 * (2.0 * 3.0 * (np.arange(4) + 1.0))  # each launch rounds in float32: a few ulp
    np.testing.assert_allclose(ys[0].numpy(), expected, rtol=4 * np.finfo(np.float32).eps)
    if wp.get_device(device).is_cpu:  # CUDA's replays are cmd.launch itself
        p.k = 100.0  # after the packing: not seen by the replay
        before = ys[0].numpy().copy()
        replay[0]()
        np.testing.assert_array_equal(ys[0].numpy(), before + 2.0 * 3.0 * (np.arange(4) + 1.0))


def test_force_kernel_launch_bounds_follow_the_environment():
    """DEM_WARP_FORCE_BLOCKS=N asks CUDA for N resident blocks of 256 (__launch_bounds__(256, N)) on the force
    kernel, for timing it on a card (benchmarks/gpu_session.sh bounds); unset, the measured fastest, 3; 0, no
    bounds.  A bad value is an error naming the variable.  (Each case in a fresh interpreter: the environment
    is read once, on first use, by options_from_environment.)"""
    import subprocess
    import sys
    code = ("import warp as wp; wp.config.quiet = True; import dem_warp.kernels.forces as F; "
            "o = F.options_from_environment(); "
            "print(F.force_kernel_for(0, True, True, blocks=o.blocks).options.get('launch_bounds'))")
    for value, expected in (("2", "(256, 2)"), ("0", "None"), (None, "(256, 3)")):
        env = {k: v for k, v in __import__("os").environ.items() if k != "DEM_WARP_FORCE_BLOCKS"}
        if value is not None:
            env["DEM_WARP_FORCE_BLOCKS"] = value
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
        assert out.stdout.strip().splitlines()[-1] == expected, (value, out.stdout)
    env = dict(__import__("os").environ, DEM_WARP_FORCE_BLOCKS="two")
    bad = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert bad.returncode != 0 and "DEM_WARP_FORCE_BLOCKS" in bad.stderr


def test_force_options_are_a_solver_option_and_nothing_is_read_at_import(monkeypatch):
    """Solver(force_options=ForceOptions(...)) is what its launches use; without it the Solver takes
    options_from_environment() (the one place DEM_WARP_FORCE_BLOCKS / DEM_WARP_CUDA_PLATES are read, on first
    use: importing the kernels reads neither).  Bad blocks are refused by name."""
    import subprocess
    import sys

    from dem_warp.kernels import forces as F
    code = ("import os, warp as wp; wp.config.quiet = True; import dem_warp.kernels.forces as F; "
            "os.environ['DEM_WARP_CUDA_PLATES'] = '0'; print(F.options_from_environment())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={k: v for k, v in __import__("os").environ.items() if not k.startswith("DEM_WARP_")})
    assert out.stdout.strip().splitlines()[-1] == "ForceOptions(blocks=3, plates=False)"  # set after the import
    import dem_warp as dw
    from dem_warp.errors import ConfigError
    from helpers import builder
    b = builder({"s": (2600.0, 1.0e7, 0.3)}, {("s", "s"): (0.4, 0.4, 0.1)})
    b.add_particles(np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0]]), 0.004, "s")
    model = b.finalize("cpu")
    chosen = F.ForceOptions(blocks=0, plates=False)
    assert dw.Solver(model, dt=1e-6, force_options=chosen).force_options is chosen
    monkeypatch.setattr(K, "options_from_environment", lambda: F.ForceOptions(blocks=2, plates=False))
    assert dw.Solver(model, dt=1e-6).force_options == F.ForceOptions(blocks=2, plates=False)
    with pytest.raises(ConfigError, match="ForceOptions.blocks"):
        F.ForceOptions(blocks=-1)


def test_force_kernel_variants_and_their_contract():
    """force_kernel_for makes one kernel per configuration, the same object when asked again, and refuses a
    list layout that is none of 0, 1, 2; launch_forces refuses a list layout its arguments contradict."""
    a = K.force_kernel_for(1, False, True)
    assert K.force_kernel_for(1, False, True) is a
    assert K.force_kernel_for(1, True, True) is not a and K.force_kernel_for(2, False, True) is not a
    with pytest.raises(ValueError, match="half is 0, 1 or 2"):
        K.force_kernel_for(3, False, False)
    with pytest.raises(ValueError, match="order goes with half = 2"):
        K.launch_forces(None, None, None, None, None, dt=1e-5, use_bonds=0, contact_bonded=1, half=2, chunk=1,
                        halt=None, dim=1)


def test_cuda_plates_follow_the_environment():
    """DEM_WARP_CUDA_PLATES=1 (or unset: the default, measured faster) puts a plate's plane into CUDA's force
    kernel (benchmarks/gpu_session.sh plates); 0 leaves it out; another value is an error naming the variable
    (a fresh interpreter each: read once, on first use)."""
    import os
    import subprocess
    import sys
    code = ("import warp as wp; wp.config.quiet = True; import dem_warp.kernels.forces as F; "
            "print(F.options_from_environment().plates)")
    for value, expected in (("1", "True"), ("0", "False"), (None, "True")):
        env = {k: v for k, v in os.environ.items() if k != "DEM_WARP_CUDA_PLATES"}
        if value is not None:
            env["DEM_WARP_CUDA_PLATES"] = value
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
        assert out.stdout.strip().splitlines()[-1] == expected, (value, out.stdout)
    bad = subprocess.run([sys.executable, "-c", code], env=dict(os.environ, DEM_WARP_CUDA_PLATES="yes"),
                         capture_output=True, text=True)
    assert bad.returncode != 0 and "DEM_WARP_CUDA_PLATES" in bad.stderr


def test_plates_plane_is_in_the_cpu_kernel_and_on_cuda_as_the_options_say():
    """force_variant compiles a plate's plane, and no launch bounds, into the CPU's force kernel whatever the
    options; CUDA's takes ForceOptions.plates and .blocks."""
    from dem_warp.kernels import forces as F
    probes = K.Probes()
    probes.count = 0
    off = F.ForceOptions(blocks=2, plates=False)
    assert F.force_variant(1, probes, 1, device="cpu", options=off) is K.force_kernel_for(1, False, False, True,
                                                                                             True, 0)
    assert F.force_variant(1, probes, 1, device="cpu") is not K.force_kernel_for(1, False, False, True, False)
    if wp.is_cuda_available():
        assert F.force_variant(0, probes, 1, device="cuda:0", options=off) is K.force_kernel_for(
            0, False, False, True, False, 2)
        on = F.ForceOptions(blocks=3, plates=True)
        assert F.force_variant(0, probes, 1, device="cuda:0", options=on) is K.force_kernel_for(
            0, False, False, True, True, 3)


@pytest.mark.parametrize("threads", [None, 2])
def test_probes_change_no_particle_bit(device, threads):
    """Probes only read: the same bed with and without two probes (the force kernel's variants with and without
    the probe sums, bonds and walls in both; serial, and the slab layout's variant on two CPU threads) gives
    every particle's x, v, omega and force bit for bit over 200 steps, while the probes did sum moments.  (With
    the step's products contracted into fused multiply-adds, kernels.common.STEP_MODULE_OPTIONS, this fails
    when the probes' sums reuse the lever product of the torque.)"""
    if threads and wp.get_device(device).is_cuda:
        pytest.skip("threads: a CPU option")
    import dem_warp as dw
    from dem_warp import geometry
    from helpers import builder
    R = 0.004
    out = []
    for with_probes in (False, True):
        b = builder({"s": (2600.0, 1.0e7, 0.3)}, {("s", "s"): (0.4, 0.4, 0.1)}, gravity=(0.0, 0.0, -9.81))
        g = np.stack(np.meshgrid(np.arange(5), np.arange(5), np.arange(6), indexing="ij"), -1).reshape(-1, 3)
        x = g * (2.0 * R * 0.9995) + R + np.random.default_rng(3).uniform(0, 0.05 * R, g.shape)
        b.add_particles(x, R, "s")
        for name, (v, t) in geometry.open_box_plates([0, 0, 0], [0.05, 0.05, 0.1]).items():
            b.add_wall(dw.Wall(name, v, t, "s"))
        model = b.finalize(device)
        probes = K.make_probes([[0.02, 0.02, 0.01]], 0.01, model.particle_count, device) if with_probes else None
        solver = dw.Solver(model, dt=2e-5, probes=probes, threads=threads)
        state = model.state()
        c = solver.contacts(state)
        bonds = dw.Bonds.form(model, state, c, dw.bond_params(5e8, 5e8, 1e5, 1e5, 0.8 * R), contact_radius=1.05 * R)
        solver.advance(state, c, bonds, 200)
        out.append([a.numpy() for a in (state.x, state.v, state.omega, state.f)])
        if with_probes:
            assert np.abs(probes.moment_impulse.numpy()).max() > 0
    for a, b_ in zip(*out):
        np.testing.assert_array_equal(a, b_)
