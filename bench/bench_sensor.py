"""Latency of the streaming sensor per 50 Hz tick, one thread (issue 12 targets).

Prints, as tables:

* per-tick latency p50 / p99 / max of the whole sensor (``VirtualSensor.step``: input
  checks, VMM-1, VMM-2, ring buffer, ML model, fusion) for the torch and onnxruntime
  backends and the compact and paper Informer* presets;
* the ML forward pass alone per preset and backend, beside its FLOP floor (the forward
  pass's multiply-adds, counted by torch's FLOP counter, at the measured sgemm peak):
  p50 / floor and p99 / p50; and beside the same pass's matrix products and convolutions
  replayed alone, in order, in the backend's own library (MKL for torch, MLAS for
  onnxruntime): the cost of those shapes with every other operator free, a bound that
  the FLOP floor, taken on one 1024³ product, does not see;
* the cost per tick of everything except the ML model (input checks + VMMs + fusion),
  of the input checks alone (``InputGuard.check``) and of VMMs + fusion alone, with
  their ratio;
* replay throughput (a recording through the sensor, as a multiple of real time),
  measured on ``--replay-seconds`` of 50 Hz data and extrapolated to one hour;
* the machine: CPU, load average, measured fp32 sgemm peak of one thread.

Latency does not depend on the weights, so the ML models are freshly initialised
presets; the VMM-2, normaliser and fusions come from a sensor bundle (``--sensor DIR``,
default: a tiny bundle fitted into a temporary folder, about a minute).

    python bench/bench_sensor.py                     # ~5 min on a quiet core
    python bench/bench_sensor.py --sensor runs/sensor --ticks 2000 --json out.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from uahl.data.synthetic import synthetic_recording
from uahl.fusion import row_predictor
from uahl.ml.registry import build_model, make_config
from uahl.sensor import VirtualSensor
from uahl.sensor.onnx_export import export_onnx

TARGETS_MS = {"compact p99": 1.0, "paper p50": 12.0, "VMMs + fusion": 0.2}


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def sgemm_peak(n: int = 1024, repeats: int = 7) -> float:
    """GFLOP/s of an n³ fp32 matrix product on the current torch threads (best of)."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    best = min(_timed(lambda: a @ b) for _ in range(repeats))
    return 2 * n**3 / best / 1e9


def _timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def percentiles(seconds: list[float]) -> dict[str, float]:
    ms = np.asarray(seconds) * 1e3
    return {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)),
            "max": float(ms.max()), "mean": float(ms.mean())}  # fmt: skip


def with_preset(bundle, preset: str):
    cfg = make_config("informer_star", preset, **_window(bundle))
    torch.manual_seed(0)
    model = build_model("informer_star", cfg).eval()
    n = bundle.normalizer
    model.set_target_scaling(n.target_mean, n.target_std)
    return dataclasses.replace(bundle, ml_model=model, ml_config=cfg, window=cfg)


def _window(bundle) -> dict:
    w = bundle.window
    return {"encoder_length": w.encoder_length, "context_length": w.context_length,
            "forecast_length": w.forecast_length}  # fmt: skip


def forward_flops(bundle) -> float:
    """FLOPs (2 per multiply-add) of one forward pass of the bundle's ML model."""
    from torch.utils.flop_counter import FlopCounterMode

    from uahl.sensor.backends import example_window, si_module

    x_enc, x_dec = example_window(bundle.window)
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        si_module(bundle.ml_model)(x_enc, x_dec)
    return float(counter.get_total_flops())


PRODUCT_OPS = ("addmm", "mm", "bmm", "convolution")
"""The aten operators that carry the forward pass's multiply-adds."""


def matrix_products(bundle) -> list[tuple]:
    """The forward pass's matrix products in order: ``(op, args, kwargs, constant)`` with
    ``constant[i]`` True where argument i is (a view of) a weight or buffer."""
    from torch.utils._python_dispatch import TorchDispatchMode

    from uahl.sensor.backends import example_window, si_module

    module = si_module(bundle.ml_model)
    weights = {t.untyped_storage().data_ptr()
               for t in [*module.parameters(), *module.buffers()]}  # fmt: skip
    ops = []

    class Record(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            out = func(*args, **(kwargs or {}))
            if func.overloadpacket.__name__ in PRODUCT_OPS:
                held = tuple(a.detach().clone() if isinstance(a, torch.Tensor) else a
                             for a in args)  # fmt: skip
                const = tuple(isinstance(a, torch.Tensor)
                              and a.untyped_storage().data_ptr() in weights for a in args)
                ops.append((func, held, dict(kwargs or {}), const))
            return out

    x_enc, x_dec = example_window(bundle.window)
    g = torch.Generator().manual_seed(0)
    x_enc, x_dec = torch.randn(x_enc.shape, generator=g), torch.randn(x_dec.shape, generator=g)
    with torch.no_grad(), Record():
        module(x_enc, x_dec)
    return ops


def products_torch(ops, ticks: int, warmup: int = 20) -> list[float]:
    """The recorded products alone, replayed in order in torch (MKL), one thread: what the
    forward pass costs with every other operator free."""
    out = []
    for i in range(warmup + ticks):
        t = time.perf_counter()
        for func, args, kwargs, _ in ops:
            func(*args, **kwargs)
        if i >= warmup:
            out.append(time.perf_counter() - t)
    return out


class _Products(torch.nn.Module):
    """The recorded products as one graph for onnxruntime: weights as constants, every
    other operand a graph input (so no product waits on another)."""

    def __init__(self, ops) -> None:
        super().__init__()
        self.ops = ops
        for i, (_, args, _, const) in enumerate(ops):
            for j, (a, c) in enumerate(zip(args, const, strict=True)):
                if c:
                    self.register_buffer(f"w{i}_{j}", a.contiguous())

    def inputs(self) -> tuple:
        return tuple(a for _, args, _, const in self.ops
                     for a, c in zip(args, const, strict=True)
                     if isinstance(a, torch.Tensor) and not c)  # fmt: skip

    def forward(self, *xs):
        feed, outs = iter(xs), []
        for i, (func, args, kwargs, const) in enumerate(self.ops):
            call = [getattr(self, f"w{i}_{j}") if c else
                    (next(feed) if isinstance(a, torch.Tensor) else a)
                    for j, (a, c) in enumerate(zip(args, const, strict=True))]  # fmt: skip
            outs.append(func(*call, **kwargs))
        return tuple(outs)


def products_onnx(ops, folder: Path, ticks: int, warmup: int = 20) -> list[float] | None:
    """The recorded products alone in onnxruntime (MLAS), one thread; None without it."""
    try:
        import onnxruntime as ort
    except ImportError:
        return None
    module = _Products(ops).eval()
    xs = module.inputs()
    path = folder / "products.onnx"
    import warnings

    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # the TorchScript exporter, as
        torch.onnx.export(module, xs, str(path), dynamo=False, opset_version=17)  # the sensor's
    so = ort.SessionOptions()
    so.intra_op_num_threads = so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    session = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    names = [i.name for i in session.get_inputs()]
    feed = {n: x.numpy() for n, x in zip(names, xs, strict=True)}
    out = []
    for i in range(warmup + ticks):
        t = time.perf_counter()
        session.run(None, feed)
        if i >= warmup:
            out.append(time.perf_counter() - t)
    return out


def forward_latencies(backend, bundle, rec, ticks: int, warmup: int = 20) -> list[float]:
    """The ML backend alone on the sensor's window arrays (float32, contiguous)."""
    w = bundle.window
    n = bundle.normalizer
    z = ((rec.inputs - n.input_mean) / n.input_std).astype(np.float32)
    out = []
    for i in range(warmup + ticks):
        a = i % (len(z) - w.encoder_length)
        x_enc = np.ascontiguousarray(z[a : a + w.encoder_length])
        x_dec = np.zeros((w.context_length + w.forecast_length + 1, z.shape[1]), np.float32)
        x_dec[: w.context_length + 1] = x_enc[w.encoder_length - 1 - w.context_length :]
        t = time.perf_counter()
        backend(x_enc, x_dec)
        if i >= warmup:
            out.append(time.perf_counter() - t)
    return out


def guard_cost(bundle, rec, ticks: int) -> dict[str, float]:
    """Per tick: the input checks alone (``InputGuard.check`` on clean rows)."""
    from uahl.sensor.faults import InputGuard

    guard = InputGuard(bundle.params)
    rows = rec.inputs.tolist()
    out = []
    for i in range(ticks):
        row = rows[i % len(rows)]
        if i % len(rows) == 0:
            guard.reset()
        t = time.perf_counter()
        guard.check(row)
        out.append(time.perf_counter() - t)
    return percentiles(out)


def tick_latencies(sensor: VirtualSensor, rec, ticks: int, warmup: int) -> list[float]:
    rows, times = rec.inputs.tolist(), rec.time.tolist()
    out = []
    for i in range(warmup + ticks):
        j = i % len(rows)
        if j == 0 and i:
            sensor.reset()  # a fresh pass: no jump in time
        t = time.perf_counter()
        sensor.step(rows[j], times[j])
        if i >= warmup:
            out.append(time.perf_counter() - t)
    return out


class _NoModel:
    """A backend that returns a fixed forecast: the sensor's cost without the ML model."""

    name = "none"

    def __init__(self, forecast: int) -> None:
        self.beta = np.full(forecast + 1, 0.01)
        self.var = np.full(forecast + 1, 1e-4)

    def __call__(self, x_enc, x_dec):
        return self.beta, self.var


def vmm_fusion_cost(bundle, rec, ticks: int) -> dict[str, float]:
    """Per tick: VMM-1 + VMM-2 updates and the fusion of one row, no input checks, no ML."""
    from uahl.physics.vmm1 import Vmm1

    vmm1, vmm2 = Vmm1(bundle.params), bundle.vmm2.stream()
    record = bundle.fusions[bundle.default_fusion]
    fusion = row_predictor(record.estimator)
    rows = rec.inputs.tolist()
    k = len(record.columns)
    h = np.full((1, k), 1e-4)
    vm, fu = [], []
    for i in range(ticks):
        row = rows[i % len(rows)]
        t0 = time.perf_counter()
        vmm1.update(row)
        vmm2.update(row)
        t1 = time.perf_counter()
        fusion.predict(h, return_var=True)
        t2 = time.perf_counter()
        vm.append(t1 - t0)
        fu.append(t2 - t1)
    total = [a + b for a, b in zip(vm, fu, strict=True)]
    return {"VMMs": percentiles(vm), "fusion": percentiles(fu), "VMMs + fusion": percentiles(total)}


def print_table(title: str, rows: list[tuple[str, dict]]) -> None:
    print(f"\n{title}\n")
    print("| case | p50 ms | p99 ms | max ms | mean ms |\n|---|---:|---:|---:|---:|")
    for name, p in rows:
        print(f"| {name} | {p['p50']:.3f} | {p['p99']:.3f} | {p['max']:.3f} | {p['mean']:.3f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--sensor", type=Path, default=None, help="sensor bundle folder")
    ap.add_argument("--ticks", type=int, default=1000, help="timed ticks (compact)")
    ap.add_argument("--paper-ticks", type=int, default=200, help="timed ticks (paper)")
    ap.add_argument("--replay-seconds", type=float, default=60.0)
    ap.add_argument("--presets", default="compact,paper")
    ap.add_argument("--backends", default="torch,onnx")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    from uahl.sensor import load

    tmp = tempfile.TemporaryDirectory()
    if args.sensor is None:
        import sys

        sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
        from helpers.sensor import tiny_bundle

        print("fitting a tiny sensor bundle for the VMM-2, normaliser and fusions ...")
        base = tiny_bundle(tmp.name)
    else:
        base = load(args.sensor, baselines=False)
    rec = synthetic_recording(3000, seed=7, noise=0.002)
    machine = {"cpu": cpu_name(), "cores": os.cpu_count(), "torch": torch.__version__,
               "load_before": os.getloadavg(), "sgemm_gflops_1thread": sgemm_peak()}  # fmt: skip
    results: dict = {"machine": machine, "latency": {}, "replay": {}}
    warm = 50
    lat_rows = []
    forward_rows = []
    results["forward"] = {}
    peak = machine["sgemm_gflops_1thread"]
    for preset in args.presets.split(","):
        bundle = with_preset(base, preset)
        onnx_dir = Path(tmp.name) / f"onnx-{preset}"
        flops = forward_flops(bundle)
        floor_ms = flops / (peak * 1e9) * 1e3
        ops = matrix_products(bundle)
        n = args.ticks if preset == "compact" else args.paper_ticks
        alone = {"torch": products_torch(ops, n),
                 "onnx": products_onnx(ops, Path(tmp.name), n)}  # fmt: skip
        for backend in args.backends.split(","):
            kw = {"onnx_dir": export_onnx(bundle, onnx_dir)} if backend == "onnx" else {}
            sensor = VirtualSensor(bundle, backend=backend, **kw)
            f = percentiles(forward_latencies(sensor.backend, bundle, rec, n))
            f.update(gflop=flops / 1e9, floor_ms=floor_ms, p50_over_floor=f["p50"] / floor_ms,
                     p99_over_p50=f["p99"] / f["p50"])  # fmt: skip
            if alone.get(backend) is not None:
                products = percentiles(alone[backend])["p50"]
                f.update(products_p50=products, products_over_floor=products / floor_ms)
            results["forward"][f"{preset}/{backend}"] = f
            forward_rows.append((f"{preset}, {backend}", f))
            p = percentiles(tick_latencies(sensor, rec, n, warm + bundle.window.encoder_length))
            results["latency"][f"{preset}/{backend}"] = p
            lat_rows.append((f"{preset}, {backend}, whole sensor", p))
            if preset == "compact":
                seconds = args.replay_seconds
                m = int(seconds * 50)
                replay = synthetic_recording(m, seed=11, noise=0.002)
                sensor.reset()
                t = _timed(lambda s=sensor, r=replay: s.run(r.inputs, r.time))
                results["replay"][backend] = {
                    "seconds_of_data": seconds,
                    "wall_s": t,
                    "x_real_time": seconds / t,
                    "one_hour_wall_s_extrapolated": 3600 * t / seconds,
                }
    no_ml = VirtualSensor(base)
    no_ml.backend = _NoModel(base.window.forecast_length)
    lat_rows.append(
        (
            "no ML model: input checks + VMMs + fusion",
            percentiles(tick_latencies(no_ml, rec, args.ticks, warm + 100)),
        )
    )
    results["latency"]["no_ml"] = lat_rows[-1][1]
    parts = vmm_fusion_cost(base, rec, args.ticks)
    parts["input checks"] = guard_cost(base, rec, args.ticks)
    results["parts"] = parts
    for name, p in parts.items():
        lat_rows.append((name + " alone", p))
    no_ml, vf = results["latency"]["no_ml"]["p50"], parts["VMMs + fusion"]["p50"]
    results["checks_ratio"] = {
        "no_ml_minus_vmms_fusion_p50_ms": no_ml - vf,
        "input_checks_p50_ms": parts["input checks"]["p50"],
        "vmms_fusion_p50_ms": vf,
        "(no ML − VMMs − fusion) / (VMMs + fusion)": (no_ml - vf) / vf,
        "input checks / (VMMs + fusion)": parts["input checks"]["p50"] / vf,
    }
    machine["load_after"] = os.getloadavg()
    print(f"\nCPU: {machine['cpu']} ({machine['cores']} cores), torch {machine['torch']}, "
          f"one thread; load average before {machine['load_before'][0]:.2f}, after "
          f"{machine['load_after'][0]:.2f}; measured fp32 sgemm peak "
          f"{machine['sgemm_gflops_1thread']:.1f} GFLOP/s")  # fmt: skip
    print_table("Per-tick latency (one thread)", lat_rows)
    print("\nRatios (p50, measured side by side in this run)\n")
    for name, value in results["checks_ratio"].items():
        print(f"- {name}: {value:.3f}" if "/" in name else f"- {name}: {value:.4f} ms")
    print("\nML forward pass alone, against its FLOP floor at the measured sgemm peak\n")
    print("| preset, backend | GFLOP | floor ms | p50 ms | p99 ms | p50 / floor | p99 / p50 "
          "| products alone p50 ms | products alone / floor |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name, f in forward_rows:
        cells = (f["gflop"], f["floor_ms"], f["p50"], f["p99"], f["p50_over_floor"],
                 f["p99_over_p50"], f.get("products_p50", math.nan),
                 f.get("products_over_floor", math.nan))  # fmt: skip
        print(f"| {name} | " + " | ".join(f"{c:.3f}" for c in cells) + " |")
    print("targets: p50 / floor <= 1.2, p99 / p50 <= 1.5; "
          "(no ML − VMMs − fusion) / (VMMs + fusion) < 1")
    print("products alone: the forward pass's own matrix products and convolutions (same "
          "shapes, same weights), replayed in order with nothing else, in the backend's "
          "library: no forward pass of these shapes on this machine's BLAS can be faster")
    print("\nReplay throughput (compact preset, extrapolated to one hour)\n")
    print("| backend | data s | wall s | × real time | one hour takes (s) |")
    print("|---|---:|---:|---:|---:|")
    for backend, r in results["replay"].items():
        print(f"| {backend} | {r['seconds_of_data']:.0f} | {r['wall_s']:.2f} | "
              f"{r['x_real_time']:.1f} | {r['one_hour_wall_s_extrapolated']:.0f} |")  # fmt: skip
    print(f"\nTargets: {TARGETS_MS} (ms)")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
