"""Logger jitter: what the recording loaders refuse or resample, what the agent does.

Offline (every verb that reads recordings, ``--resample``): steps within 5 % of the
median step are taken as they are; larger deviations are refused with a hint naming
``--resample``, which interpolates onto the median-step grid. Online (the agent): the
derivative stencils assume the model's sample period, so the samples' time stamps only
decide order and gaps: jitter below half a period changes nothing (M bit for bit
equal), a step over 1.5 periods is a gap (reset, counted), a stamp going backwards is
``out_of_order`` (``docs/connecting.md``, "Irregular stamps").
"""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from pwmp.agent.ingest import RobotInput
from pwmp.agent.join import JoinParams
from pwmp.agent.worker import GAP_PERIODS
from pwmp.cli import main
from pwmp.models.core.errors import RecordingError
from pwmp.models.core.recording import Recording, load_recording, save_recording


def _healthy():
    from pwmp.models.sim.simulate import simulate

    return simulate(1, 8.0, seed=11)


def _with_t(rec: Recording, t: np.ndarray) -> Recording:
    return Recording(t=t, q=rec.q, tau=rec.tau, trajectory=rec.trajectory, qd=rec.qd,
                     qdd=rec.qdd, fault=rec.fault, source=rec.source)


def _stamps(n: int, dt: float, kind: str, seed: int = 0) -> np.ndarray:
    k = np.arange(n, dtype=float)
    if kind == "uniform":
        return k * dt
    if kind == "jitter":            # a 1 kHz-style logger: each stamp off by up to 20 %
        return (k + np.random.default_rng(seed).uniform(-0.2, 0.2, n)) * dt
    if kind == "alternating":       # 10/12 ms steps: 0.909 / 1.091 of their mean
        steps = np.where(np.arange(n - 1) % 2 == 0, 10.0, 12.0) / 11.0 * dt
        return np.concatenate([[0.0], np.cumsum(steps)])
    raise ValueError(kind)


# ------------------------------------------------------------------ offline: loaders


@pytest.mark.parametrize("kind, accepted", [("uniform", True), ("jitter", False),
                                            ("alternating", False)])
def test_loader_tolerance_and_hint(tmp_path, kind, accepted):
    rec = _healthy()
    dt = float(np.median(np.diff(rec.t)))
    path = save_recording(_with_t(rec, _stamps(rec.n_samples, dt, kind)),
                          tmp_path / "log.csv")
    if accepted:
        assert load_recording(path).n_samples == rec.n_samples
        return
    with pytest.raises(RecordingError, match=r"by more than 5% \(give --resample"):
        load_recording(path)
    out = load_recording(path, resample=True)
    steps = np.diff(out.t)
    np.testing.assert_allclose(steps, steps[0], rtol=1e-9)     # a uniform grid


def test_small_jitter_is_accepted_as_it_is(tmp_path):
    rec = _healthy()
    dt = float(np.median(np.diff(rec.t)))
    k = np.arange(rec.n_samples)
    t = (k + np.random.default_rng(1).uniform(-0.01, 0.01, k.size)) * dt   # ±2 % steps
    path = save_recording(_with_t(rec, t), tmp_path / "log.csv")
    got = load_recording(path)
    np.testing.assert_allclose(got.t, t, rtol=0, atol=1e-12)              # untouched


@pytest.mark.parametrize("verb", ["detect", "evaluate", "calibrate", "plot", "inject",
                                  "import"])
def test_every_reading_verb_refuses_with_the_hint_and_takes_resample(
        tmp_path, capsys, model_file, verb):
    rec = _healthy()
    dt = float(np.median(np.diff(rec.t)))
    path = save_recording(_with_t(rec, _stamps(rec.n_samples, dt, "alternating")),
                          tmp_path / "log.csv")
    argv = {"detect": ["detect", str(model_file), str(path)],
            "evaluate": ["evaluate", str(model_file), str(path)],
            "calibrate": ["calibrate", str(model_file), str(path), "-o",
                          str(tmp_path / "c.pwmp")],
            "plot": ["plot", str(model_file), str(path), "-o", str(tmp_path / "p.png")],
            "inject": ["inject", str(path), str(tmp_path / "f.csv"), "--kind", "bias",
                       "--axis", "1", "--size", "0.1", "--start", "1", "--end", "2"],
            "import": ["import", str(path), str(tmp_path / "i.csv")],
            }[verb]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"pwmp {verb}:" in err and "give --resample" in err
    assert len(err.strip().splitlines()[-1]) > 0 and "Traceback" not in err
    assert main([*argv, "--resample"]) == 0, capsys.readouterr().err


@pytest.mark.parametrize("verb", ["detect", "evaluate", "calibrate", "plot"])
def test_a_model_verb_refuses_another_rate_and_resamples_onto_the_models(
        tmp_path, capsys, model_file, verb):
    """A recording at 500 Hz under a 250 Hz model: refused in one line (the stencil and
    the windows count the model's samples), and with ``--resample`` interpolated onto
    the model's step, not the recording's own."""
    from pwmp.models.sim.simulate import simulate

    path = save_recording(simulate(2, 10.0, seed=3, rate_hz=500.0), tmp_path / "fast.csv")
    out = {"calibrate": ["-o", str(tmp_path / "c.pwmp")],
           "plot": ["-o", str(tmp_path / "p.png")]}.get(verb, [])
    argv = [verb, str(model_file), str(path), *out]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].endswith("sampled every 2 ms, the model at 4 ms: record at the "
                            "model's rate, or give --resample to interpolate onto it"), err
    assert main([*argv, "--resample"]) in (0, 1), capsys.readouterr().err
    assert "Traceback" not in capsys.readouterr().err


# ------------------------------------------------------------------ online: the agent


def _agent_M(model_file, rec: Recording, t: np.ndarray):
    """Single-sample ``joint_samples`` messages stamped ``t`` through the agent's
    decoder, join (``max_gap`` capped as the worker caps it) and the real pipeline."""
    from pwmp.models.core.modelfile import load_model
    from pwmp.models.core.pipeline import RobotPipeline

    model = load_model(model_file)
    pipe = RobotPipeline(model)
    ri = RobotInput("r1", model.n_axes,
                    JoinParams(max_gap=GAP_PERIODS * model.features.dt))
    msgs = [("sample", msgpack.packb({"t": float(t[i]), "q": rec.q[i].tolist(),
                                      "tau": rec.tau[i].tolist(), "seq": i}),
             "application/msgpack") for i in range(rec.n_samples)]
    Ms = []
    for a in range(0, len(msgs), 97):
        for seg in ri.take(msgs[a:a + 97]):
            if seg.reset:
                pipe.reset()
            Ms.append(pipe.update(seg.t, seg.q, seg.tau).M)
    return np.concatenate(Ms), ri.joiner.counts


@pytest.mark.parametrize("kind", ["jitter", "alternating"])
def test_agent_ignores_stamp_jitter_below_half_a_period(model_file, kind):
    rec = _healthy()
    dt = float(np.median(np.diff(rec.t)))
    clean, c0 = _agent_M(model_file, rec, _stamps(rec.n_samples, dt, "uniform"))
    got, c = _agent_M(model_file, rec, _stamps(rec.n_samples, dt, kind, seed=3))
    assert c["gaps"] == 0 and c["direct"] == rec.n_samples
    assert sum(sum(r.values()) for r in c["dropped"].values()) == 0
    np.testing.assert_array_equal(got, clean)       # bit for bit: stamps only order
    assert np.isfinite(clean).any()


def test_agent_a_step_over_one_and_a_half_periods_is_a_counted_gap(model_file):
    rec = _healthy()
    dt = float(np.median(np.diff(rec.t)))
    t = _stamps(rec.n_samples, dt, "uniform")
    t[1000:] += 0.6 * dt                # one 1.6-period step: a lost-sample-sized hole
    t[1500:] += 0.4 * dt                # a 1.4-period step: still continuous
    _, c = _agent_M(model_file, rec, t)
    assert c["gaps"] == 1 and c["direct"] == rec.n_samples


def test_resample_onto_a_given_step():
    """``resample`` = a step: every trajectory on t0 + k·step inside its own span."""
    from pwmp.models.core.recording import check_timeline
    from pwmp.models.sim.simulate import simulate

    rec = simulate(2, 4.0, seed=3, rate_hz=500.0)
    out = check_timeline(rec, resample=0.004)
    for s in out.segments():
        np.testing.assert_allclose(np.diff(out.t[s]), 0.004, rtol=1e-9)
        assert out.t[s][0] == rec.t[rec.trajectory == out.trajectory[s.start]][0]
    assert abs(out.n_samples - rec.n_samples / 2) <= 2
    with pytest.raises(RecordingError, match="resampling step must be positive"):
        check_timeline(rec, resample=-1.0)
