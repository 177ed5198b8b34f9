"""Smoke test of the GRU baseline of benchmarks/gru_baseline.py (needs torch)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
if str(BENCH) not in sys.path:
    sys.path.insert(0, str(BENCH))

import gru_baseline as gb

from pwmp.models.sim.simulate import simulate


@pytest.fixture(scope="module")
def prepared():
    train = simulate(3, 4.0, seed=1)
    test = simulate(1, 4.0, seed=2)
    return gb.prepare(train, test)


def test_tiny_gru_learns_and_predicts(prepared):
    torch.set_num_threads(2)
    torch.manual_seed(0)
    _, _, _, tr, te = prepared
    L, hidden = 4, 8
    model = gb.build_model(tr.Xn.shape[1], tr.Y.shape[1], hidden)
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    loss_fn = torch.nn.GaussianNLLLoss()
    rng = np.random.default_rng(0)
    starts = gb.window_starts(tr.segs, L, rng)
    # the windows never cross a trajectory boundary
    ends = starts + L
    assert all(any(a <= s and e <= b for a, b in tr.segs) for s, e in zip(starts, ends))
    fixed = starts[rng.permutation(starts.size)[:256]]
    before = gb.nll_of(model, loss_fn, tr.Xn, tr.Y, fixed, L)
    for _ in range(40):
        s = rng.choice(starts, size=gb.BATCH, replace=False)
        xb = torch.from_numpy(gb.gather(tr.Xn, s, L))
        yb = torch.from_numpy(gb.gather(tr.Y, s, L))
        mean, logvar = model(xb)
        loss = loss_fn(mean, yb, torch.exp(logvar))
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = gb.nll_of(model, loss_fn, tr.Xn, tr.Y, fixed, L)
    assert np.isfinite(after) and after < before

    model.eval()
    pred = gb.predict(model, te, L)
    assert pred.shape == te.Y.shape == (te.Xn.shape[0], 4)
    assert np.isfinite(pred).all()
    # every row is predicted exactly once, from inside its own trajectory
    first = te.segs[0]
    alone = gb.predict(model, type("P", (), {"Xn": te.Xn[first[0]:first[1]],
                                             "Y": te.Y[first[0]:first[1]],
                                             "segs": [(0, first[1] - first[0])]})(), L)
    np.testing.assert_allclose(alone, pred[first[0]:first[1]], rtol=1e-5, atol=1e-6)


def test_train_gru_respects_budget(prepared):
    torch.set_num_threads(2)
    _, _, _, tr, _ = prepared
    res = gb.train_gru(tr, seq_len=4, hidden=8, budget=1.0, seed=0)
    assert res["n_params"] == gb.n_params(res["model"]) > 0
    assert res["batches"] >= 1 and res["epochs"] > 0
    assert res["train_seconds"] < 15.0
    assert res["curve"][0]["val_nll"] >= res["best_val_nll"]
