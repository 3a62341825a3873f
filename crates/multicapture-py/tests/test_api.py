"""The Python package against the CLI: same bytes, same messages, no copies."""

import json
import threading
import time

import numpy as np
import pytest

import multicapture as mc
from conftest import SIM, cli_error, run_cli


def read(p):
    return p.read_bytes()


# ------------------------------------------------------------ same results


@pytest.mark.parametrize(
    "estimator,motion",
    [("blue", None), ("blue", "paper"), ("blue", "oracle"), ("paper", None), ("liu", None)],
)
def test_load_reconstruct_equals_the_cli_byte_for_byte(cli, sim_stack, tmp_path, estimator, motion):
    flags = ["--estimator", estimator] + (["--motion", motion] if motion else [])
    blue = estimator == "blue"
    extra = ["--variance", tmp_path / "cli.var.npy", "--chi2", tmp_path / "cli.chi2.npy"] if blue else []
    run_cli(cli, "reconstruct", sim_stack, *flags, "--out", tmp_path / "cli.exr",
            "--kept", tmp_path / "cli.kept.npy", *extra, "--quiet")
    stack = mc.load(sim_stack)
    r = mc.reconstruct(stack, motion=motion, estimator=estimator)
    kw = dict(variance=tmp_path / "py.var.npy", chi2=tmp_path / "py.chi2.npy") if blue else {}
    r.save(tmp_path / "py.exr", kept=tmp_path / "py.kept.npy", **kw)
    assert read(tmp_path / "py.exr") == read(tmp_path / "cli.exr")
    assert read(tmp_path / "py.kept.npy") == read(tmp_path / "cli.kept.npy")
    if blue:
        assert read(tmp_path / "py.var.npy") == read(tmp_path / "cli.var.npy")
        assert read(tmp_path / "py.chi2.npy") == read(tmp_path / "cli.chi2.npy")
    # the arrays themselves, against the CLI's float files
    run_cli(cli, "reconstruct", sim_stack, *flags, "--out", tmp_path / "cli.npy", "--quiet")
    np.testing.assert_array_equal(r.image, np.load(tmp_path / "cli.npy"))
    assert r.image.view(np.uint32).tobytes() == np.load(tmp_path / "cli.npy").view(np.uint32).tobytes()


def test_simulate_equals_the_cli_byte_for_byte(cli, sim_stack, tmp_path):
    opts = dict(window="60,60,48,40", border=6, motion="linear:3,2", seed=7)
    stack = mc.simulate("chart:dead-leaves", **opts)
    stack.save(tmp_path / "stack.npy")
    for name in ["stack.npy", "stack.json", "stack.truth.npy"]:
        assert read(tmp_path / name) == read(sim_stack.parent / name), name
    # window as a sequence, a fixed ADC gain and a field motion, too
    args = ["--scene", "chart:checker", "--window", "1,1,32,30", "--motion", "rotation:3",
            "--adc-gain", "40", "--adc-bits", "10", "--captures", "8", "--seed", "2", "--quiet"]
    run_cli(cli, "simulate", *args, "--out", tmp_path / "rot_cli.npy")
    s = mc.simulate("chart:checker", window=(1, 1, 32, 30), motion="rotation:3", adc_gain=40,
                    adc_bits=10, captures=8, seed=2)
    s.save(tmp_path / "rot_py.npy")
    for suffix in [".npy", ".truth.npy", ".motion.npy"]:
        assert read(tmp_path / f"rot_py{suffix}") == read(tmp_path / f"rot_cli{suffix}"), suffix


def test_evaluate_has_the_cli_keys_and_values(cli, sim_stack, tmp_path):
    run_cli(cli, "reconstruct", sim_stack, "--out", tmp_path / "img.exr", "--quiet")
    want = json.loads(run_cli(cli, "evaluate", tmp_path / "img.exr", "--truth", sim_stack, "--json").stdout)
    stack = mc.load(sim_stack)
    got = mc.evaluate(mc.reconstruct(stack).image, stack)
    assert got == want
    assert set(got) == {"paper_std", "rmse", "psnr_db", "ssim"}
    # reading the written image back gives the same scores
    assert mc.evaluate(mc.read_image(tmp_path / "img.exr"), stack) == want


# ---------------------------------------------------------------- messages


def bad_sidecar(src, tmp_path, **change):
    meta = json.loads(src.with_suffix(".json").read_text())
    meta.update(change)
    d = tmp_path / "bad"
    d.mkdir(exist_ok=True)
    (d / "s.npy").write_bytes(src.read_bytes())
    (d / "s.json").write_text(json.dumps(meta))
    (d / "s.truth.npy").write_bytes(src.with_name("stack.truth.npy").read_bytes())
    return d / "s.npy"


def test_bad_input_raises_the_cli_message(cli, sim_stack, tmp_path):
    out = tmp_path / "o.exr"
    cases = []
    cases.append(tmp_path / "missing.npy")
    cases.append(bad_sidecar(sim_stack, tmp_path, tau_s=-1))
    nan = tmp_path / "nan"
    nan.mkdir()
    data = np.load(sim_stack)
    data[3, 2, 1] = np.nan
    np.save(nan / "s.npy", data)
    (nan / "s.json").write_text(sim_stack.with_suffix(".json").read_text())
    (nan / "s.truth.npy").write_bytes(sim_stack.with_name("stack.truth.npy").read_bytes())
    cases.append(nan / "s.npy")
    txt = tmp_path / "notes.txt"
    txt.write_text("hello")
    cases.append(txt)
    for path in cases:
        want = cli_error(cli, "reconstruct", path, "--out", out)
        with pytest.raises(mc.MulticaptureError) as e:
            mc.reconstruct(mc.load(path))
        assert str(e.value) == want, path
    stack = mc.load(sim_stack)
    for flags, kw in [
        (["--estimator", "best"], dict(estimator="best")),
        (["--motion", "magic"], dict(motion="magic")),
        (["--estimator", "paper", "--motion", "auto"], dict(estimator="paper", motion="auto")),
    ]:
        want = cli_error(cli, "reconstruct", sim_stack, *flags, "--out", out)
        with pytest.raises(mc.MulticaptureError) as e:
            mc.reconstruct(stack, **kw)
        assert str(e.value) == want, flags
    for flags, kw in [
        (["--qe", "2"], dict(qe=2.0)),
        (["--captures", "1"], dict(captures=1)),
        (["--motion", "wobble:3"], dict(motion="wobble:3")),
        (["--window", "1,1,0,5"], dict(window="1,1,0,5")),
    ]:
        want = cli_error(cli, "simulate", "--scene", "chart:checker", *flags, "--out", tmp_path / "x.npy")
        with pytest.raises(mc.MulticaptureError) as e:
            mc.simulate("chart:checker", **kw)
        assert str(e.value) == want, flags
    assert not out.exists()


def test_stack_checks_arrays_and_sidecar(sim_stack):
    meta = json.loads(sim_stack.with_suffix(".json").read_text())
    good = np.zeros((5, 4, 3), np.float32)
    with pytest.raises(mc.MulticaptureError, match="2 frames: need the reset read"):
        mc.Stack(np.zeros((2, 4, 3), np.float32), meta)
    with pytest.raises(mc.MulticaptureError, match=r"data: array has shape \[4, 3\] \(2 dimensions\)"):
        mc.Stack(np.zeros((4, 3), np.float32), meta)
    with pytest.raises(mc.MulticaptureError, match="dtype complex64 is not supported"):
        mc.Stack(good.astype(np.complex64), meta)
    bad = good.copy()
    bad[1, 2, 0] = np.inf
    with pytest.raises(mc.MulticaptureError, match=r"value inf at \(frame, row, col\) = \(1, 2, 0\)"):
        mc.Stack(bad, meta)
    with pytest.raises(mc.MulticaptureError, match="meta: .*tau_s"):
        mc.Stack(good, {k: v for k, v in meta.items() if k != "tau_s"})
    with pytest.raises(mc.MulticaptureError, match="truth image is 2x2 but the frames are 4x3"):
        mc.Stack(good, meta, truth=np.zeros((2, 2), np.float32))
    assert issubclass(mc.MulticaptureError, ValueError)


# ------------------------------------------------------------ zero copy


def test_float32_input_is_not_copied_in_any_layout(sim_stack):
    loaded = mc.load(sim_stack)
    meta = loaded.meta
    ref = mc.reconstruct(loaded)
    c = np.ascontiguousarray(loaded.data)
    f = np.asfortranarray(loaded.data)
    strided = np.zeros((17, 96, 40), np.float32)[:, ::2, :]
    strided[...] = loaded.data
    for arr in [c, f, strided]:
        s = mc.Stack(arr, meta, truth=loaded.truth)
        assert s.data is arr
        r = mc.reconstruct(s)
        assert r.image.tobytes() == ref.image.tobytes()
    converted = mc.Stack(c.astype(np.float64), meta)
    assert converted.data.dtype == np.float32
    # results: float32, C order, handed over without a copy
    for a in [ref.image, ref.variance, ref.kept, ref.chi2, ref.dof, ref.motion]:
        assert a.dtype == np.float32 and a.flags.c_contiguous
    assert ref.motion.shape == (16, 48, 40, 2)
    assert ref.estimator == "blue" and ref.motion_method == "auto"


def test_attributes_are_the_sidecar_fields(sim_stack):
    s = mc.load(sim_stack)
    meta = json.loads(sim_stack.with_suffix(".json").read_text())
    assert s.meta == meta
    assert (s.captures, s.rows, s.cols) == (16, 48, 40)
    for field in ["mode", "units", "tau_s", "read_noise_e", "gain_e_per_dv", "adc_bits",
                  "full_well_e", "cds_applied", "adc_rounding", "adc_clips"]:
        assert getattr(s, field) == meta[field], field
    assert s.dark_current_e_per_s == meta.get("dark_current_e_per_s", 0.0)
    assert s.truth.shape == (48, 40) and s.motion_field is None
    assert "16 captures of 48x40" in repr(s)


def test_save_then_load_round_trip(sim_stack, tmp_path):
    s = mc.load(sim_stack)
    s.save(tmp_path / "copy.npy")
    t = mc.load(tmp_path / "copy.npy")
    assert t.data.tobytes() == s.data.tobytes()
    s_meta, t_meta = s.meta, t.meta
    assert (s_meta["truth"].pop("image"), t_meta["truth"].pop("image")) == ("stack.truth.npy", "copy.truth.npy")
    assert t_meta == s_meta
    assert t.truth.tobytes() == s.truth.tobytes()
    with pytest.raises(mc.MulticaptureError, match="ending in .npy"):
        s.save(tmp_path / "copy.tif")


# ----------------------------------------------------- GIL and progress


def test_the_gil_is_released_while_reconstructing():
    stack = mc.simulate("chart:dead-leaves", window="1,1,160,160", motion="linear:3,3", seed=1)
    span = {}

    def work():
        span["t0"] = time.perf_counter()
        mc.reconstruct(stack)
        span["t1"] = time.perf_counter()

    ticks = []
    th = threading.Thread(target=work)
    th.start()
    while th.is_alive():
        ticks.append(time.perf_counter())
        time.sleep(0.002)
    th.join()
    inside = [t for t in ticks if span["t0"] < t < span["t1"]]
    # Holding the GIL, the loop above could not run at all during the call.
    assert len(inside) >= 5, (len(inside), span["t1"] - span["t0"])


def test_progress_callback_sees_each_phase(sim_stack):
    seen = []
    mc.reconstruct(mc.load(sim_stack), progress=lambda what, done, total: seen.append((what, done, total)))
    phases = {w for w, _, _ in seen}
    assert len(phases) >= 2, phases
    for what in phases:
        calls = [(d, t) for w, d, t in seen if w == what]
        assert calls[0][0] == 0 and calls[-1][0] == calls[-1][1]
        assert all(0 <= d <= t for d, t in calls)


def test_an_exception_in_the_callback_is_raised(sim_stack):
    def boom(what, done, total):
        raise KeyError("stop here")

    with pytest.raises(KeyError, match="stop here"):
        mc.reconstruct(mc.load(sim_stack), progress=boom)


def test_tqdm_progress(sim_stack, capsys):
    pytest.importorskip("tqdm")
    r = mc.reconstruct(mc.load(sim_stack), progress=True)
    assert r.image.shape == (48, 40)
    with pytest.raises(mc.MulticaptureError, match="progress 3"):
        mc.reconstruct(mc.load(sim_stack), progress=3)


def test_stacks_in_lists_stacks_with_sidecars(sim_stack):
    assert mc.stacks_in(sim_stack.parent) == [str(sim_stack)]


def test_a_slow_callback_that_releases_the_gil_does_not_block_the_work():
    # time.sleep releases the GIL: other threads of the library may then take
    # it to report; no lock of ours may be held across the call.
    stack = mc.simulate("chart:dead-leaves", window="1,1,160,160", motion="linear:3,3", seed=2)
    calls = []

    def slow(what, done, total):
        calls.append((what, done, total))
        time.sleep(0.15)

    r = mc.reconstruct(stack, progress=slow)
    assert r.image.shape == (160, 160) and len(calls) >= 4
    assert r.image.tobytes() == mc.reconstruct(stack).image.tobytes()
