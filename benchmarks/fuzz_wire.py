"""Fuzz the agent's payload decoders (``agent/wire.py``) at scale.

A seeded mutator over valid payloads (single samples and batches, msgpack and JSON,
the three input kinds): byte flips, truncation, insertion, splicing of two seeds,
and structural mutations (values replaced by NaN/inf/huge/wrongly typed/deeply nested
objects, times reordered or pushed far into the future, rows resized). Every input
goes through the decoder; the outcome is accepted, rejected (counted by
:class:`pwmp.agent.wire.Reason`), or a crash (any other exception: must be 0).

    python benchmarks/fuzz_wire.py --seconds 90 [--seed 1]

With ``--atheris`` (``pip install atheris``) libFuzzer drives the same target
instead (coverage-guided; it stops on the first crash and prints no table).
"""

from __future__ import annotations

import argparse
import json
import math
import random
import sys
import time
import traceback
from collections import Counter
from pathlib import Path

import msgpack
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from pwmp.agent import wire
from pwmp.agent.wire import WireError

DECODERS = {"joint_states": wire.decode_joint_states,
            "joint_torques": wire.decode_joint_torques,
            "joint_samples": wire.decode_joint_samples}
HOSTILE = [math.nan, math.inf, -math.inf, 1e308, -1e308, 2**63, -(2**63), 2**64 - 1,
           True, None, "", "1.0", b"\x00", [], {}, [[[[]]]], {"t": 0}, 0, -0.0, 5e-324]


def seeds(rng: random.Random) -> list[tuple[str, dict]]:
    out = []
    for kind in DECODERS:
        for k in (1, 2, 25, 250):
            n = rng.choice([1, 3, 6, 7])
            t = np.round(np.cumsum(np.full(k, 0.004)) + rng.uniform(0, 100), 6)
            msg = {"t": t.tolist() if k > 1 else float(t[0]),
                   "seq": list(range(k)) if k > 1 else 0,
                   "segment": [1] * k if k > 1 else 1}
            def rows(k=k, n=n):
                a = np.random.default_rng(rng.randrange(2**32)).normal(size=(k, n))
                return a.tolist() if k > 1 else a[0].tolist()
            if kind != "joint_torques":
                msg["q"] = rows()
                if rng.random() < 0.5:
                    msg["qd"] = rows()
            if kind != "joint_states":
                msg["tau"] = rows()
            out.append((kind, msg))
    return out


def mutate_obj(obj, rng: random.Random, depth: int = 0):
    """Structural mutation of a decoded message."""
    if isinstance(obj, dict) and obj:
        obj = dict(obj)
        key = rng.choice(list(obj))
        r = rng.random()
        if r < 0.15:
            del obj[key]
        elif r < 0.25:
            obj[rng.choice(["t", "q", "tau", "qd", "seq", "segment", "x", 1])] = \
                rng.choice(HOSTILE)
        else:
            obj[key] = mutate_obj(obj[key], rng, depth + 1)
        return obj
    if isinstance(obj, list) and obj:
        obj = list(obj)
        r = rng.random()
        i = rng.randrange(len(obj))
        if r < 0.2:
            obj[i] = rng.choice(HOSTILE)
        elif r < 0.35:
            obj.pop(i)
        elif r < 0.45:
            obj.insert(i, obj[rng.randrange(len(obj))])
        elif r < 0.55:
            rng.shuffle(obj)                          # times out of order
        elif r < 0.6:
            obj = obj * rng.choice([2, 50, 500])      # huge arrays
        elif r < 0.65:
            nest = obj[i]
            for _ in range(rng.choice([10, 1000])):
                nest = [nest]
            obj[i] = nest
        elif r < 0.7 and all(isinstance(x, float) for x in obj):
            obj[i] = obj[i] + rng.choice([1e9, 1e300, -1.0])  # far future / backwards
        else:
            obj[i] = mutate_obj(obj[i], rng, depth + 1)
        return obj
    if isinstance(obj, float):
        return rng.choice([rng.choice(HOSTILE), obj * -1, obj + 1e12, float("nan")])
    return rng.choice(HOSTILE)


def mutate_bytes(data: bytes, rng: random.Random, other: bytes) -> bytes:
    b = bytearray(data)
    for _ in range(rng.choice([1, 1, 2, 4, 16])):
        r = rng.random()
        if not b:
            b += bytes([rng.randrange(256)])
        elif r < 0.35:
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
        elif r < 0.5:
            b = b[: rng.randrange(len(b) + 1)]
        elif r < 0.65:
            i = rng.randrange(len(b) + 1)
            b[i:i] = bytes(rng.randrange(256) for _ in range(rng.choice([1, 4, 9])))
        elif r < 0.8:
            i = rng.randrange(len(b))
            b[i] = rng.choice([0xC1, 0xDD, 0xDF, 0xDB, 0xCB, 0xFF, 0x00, 0x90, 0x80])
        else:
            i, j = rng.randrange(len(b) + 1), rng.randrange(len(other) + 1)
            b = b[:i] + other[j:]                      # splice two seeds
    return bytes(b)


def target(kind: str, payload: bytes, encoding: str, n_axes) -> str:
    """One decode: 'accepted', a Reason value; any other exception propagates."""
    try:
        DECODERS[kind](payload, n_axes, encoding=encoding)
    except WireError as err:
        if not err.detail:
            raise AssertionError("rejection without a reason") from err
        return err.reason.value
    return "accepted"


def run(seconds: float, seed: int) -> dict:
    rng = random.Random(seed)
    pool = seeds(rng)
    encoded = [(k, msgpack.packb(m), json.dumps(m).encode(), m) for k, m in pool]
    outcomes: Counter = Counter()
    crashes: list[str] = []
    n = 0
    t0 = time.perf_counter()
    end = t0 + seconds
    while time.perf_counter() < end:
        for _ in range(200):
            kind, mp, js, obj = rng.choice(encoded)
            mode = rng.random()
            fmt = wire.JSON if rng.random() < 0.2 else wire.MSGPACK
            if mode < 0.5:
                m = mutate_obj(obj, rng)
                try:
                    payload = (json.dumps(m).encode() if fmt == wire.JSON
                               else msgpack.packb(m, use_bin_type=True))
                except (ValueError, OverflowError, TypeError, RecursionError):
                    payload = mp
            else:
                base = js if fmt == wire.JSON else mp
                payload = mutate_bytes(base, rng, rng.choice(encoded)[1])
            n_axes = rng.choice([None, 3, 6, 7])
            try:
                outcomes[target(kind, payload, fmt, n_axes)] += 1
            except Exception:  # noqa: BLE001 - a crash: recorded with its input
                crashes.append(f"{kind} {fmt} {payload[:64]!r}: "
                               f"{traceback.format_exc(limit=2)}")
            n += 1
    wall = time.perf_counter() - t0
    return {"inputs": n, "seconds": wall, "rate": n / wall, "outcomes": dict(outcomes),
            "crashes": len(crashes), "crash_samples": crashes[:5], "seed": seed}


def table(res: dict) -> str:
    lines = ["| outcome | inputs | share |", "|---|---:|---:|"]
    for k, v in sorted(res["outcomes"].items(), key=lambda kv: -kv[1]):
        lines.append(f"| {k} | {v} | {100 * v / res['inputs']:.2f} % |")
    lines.append(f"| **crashes** | **{res['crashes']}** | |")
    lines.append(f"\n{res['inputs']} inputs in {res['seconds']:.1f} s = "
                 f"{res['rate']:.0f} inputs/s (seed {res['seed']})")
    return "\n".join(lines)


def run_atheris() -> None:
    import atheris

    def one(data: bytes):
        fdp = atheris.FuzzedDataProvider(data)
        kind = list(DECODERS)[fdp.ConsumeIntInRange(0, 2)]
        enc = wire.JSON if fdp.ConsumeBool() else wire.MSGPACK
        target(kind, fdp.ConsumeBytes(fdp.remaining_bytes()), enc, None)

    atheris.Setup(sys.argv[:1] + [a for a in sys.argv[1:] if a.startswith("-")
                                  and a != "--atheris"], one)
    atheris.Fuzz()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=90.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", type=Path, help="also write the result here")
    ap.add_argument("--atheris", action="store_true")
    args, _ = ap.parse_known_args(argv)
    if args.atheris:
        run_atheris()
        return 0
    res = run(args.seconds, args.seed)
    print(table(res))
    for c in res["crash_samples"]:
        print(c, file=sys.stderr)
    if args.json:
        args.json.write_text(json.dumps(res, indent=1))
    return 1 if res["crashes"] else 0


if __name__ == "__main__":
    sys.exit(main())
