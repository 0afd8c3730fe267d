"""Online adaptation of VMM-2 on a simulated drive: minutes to the correct filter's MAE.

    python bench/bench_adaptation.py DATA [--vehicle PRESET] [--orders 0 1 2]

DATA: a simulated folder (``uahl simulate --hours 0.5 --seed 4 --out DATA``). Its
scenarios are cut into a drive (three quarters, in a shuffled order per ``--orders``
seed) and held-out evaluation scenarios (every fourth). The correctly parameterised
VMM-2 is the car's preset with the steering ratio and offset that ``identify`` finds on
DATA's onboard signals; the wrong one has both cornering stiffnesses × 0.7 and the
offset + 3°. The adaptation (``uahl.sensor.adaptation``) runs along the drive; after
every minute of driving its parameters are frozen and VMM-2 with them is scored on the
evaluation scenarios. Prints per minute the MAE ratio to the correct filter and the
estimates, and per order the first minute within 10 %.
"""

from __future__ import annotations

import argparse
import os

import numpy as np

from uahl.data.io import load_dataset
from uahl.physics.identification import IdentificationConfig, identify
from uahl.physics.vmm2 import Vmm2
from uahl.sensor.adaptation import OnlineAdaptation
from uahl.signals import DEG
from uahl.simulate.vehicles import VEHICLES

ROWS_PER_MINUTE = 3000


def split_drive(recordings, order_seed: int):
    pieces = [r.scenario(sc.scenario_id) for r in recordings for sc in r.scenarios]
    order = np.random.default_rng(order_seed).permutation(len(pieces))
    held = set(order[::4].tolist())
    return ([pieces[i] for i in order if i not in held], [pieces[i] for i in sorted(held)])


def vmm2_mae_deg(params, pieces) -> float:
    outs = Vmm2(params).run_batch([p.inputs for p in pieces])
    err = np.concatenate([np.abs(o.beta - p.target) for o, p in zip(outs, pieces, strict=True)])
    return float(np.nanmean(err) / DEG)


def correct_and_wrong(recordings, car: str):
    true = VEHICLES[car].vehicle.params
    onboard = identify(recordings, true, IdentificationConfig(n_boot=10)).params
    correct = true.with_(steering_ratio=onboard.steering_ratio,
                         steering_offset=onboard.steering_offset)
    wrong = correct.with_(cornering_stiffness_front=0.7 * correct.cornering_stiffness_front,
                          cornering_stiffness_rear=0.7 * correct.cornering_stiffness_rear,
                          steering_offset=correct.steering_offset + 3.0 * DEG)
    return correct, wrong


def minutes_to_target(drive, evaluation, correct, wrong, *, tolerance=1.1, echo=None):
    """(first minute within ``tolerance`` × the correct MAE or None, per-minute ratios,
    the adaptation at the end, the largest |offset − prior| seen)."""
    target = vmm2_mae_deg(correct, evaluation)
    ad = OnlineAdaptation(wrong)
    ratios, first, n = [], None, 0
    for piece in drive:
        for row in piece.inputs.tolist():
            ad.update(row)
            n += 1
            if n % ROWS_PER_MINUTE == 0:
                ratio = vmm2_mae_deg(ad.params(), evaluation) / target
                ratios.append(ratio)
                if first is None and ratio <= tolerance:
                    first = len(ratios)
                if echo:
                    echo(f"{len(ratios):3d} min: MAE {ratio:.3f} × correct; offset "
                         f"{ad.offset.value / DEG:.2f}° ratio {ad.ratio.value:.3f} c "
                         f"{ad.stiffness_factor:.3f}; valid {all(ad.valid().values())}")
    return first, ratios, ad


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data")
    ap.add_argument("--vehicle", default="smart_fortwo", choices=list(VEHICLES))
    ap.add_argument("--orders", type=int, nargs="+", default=[0, 1, 2])
    args = ap.parse_args()
    print(f"load average before: {os.getloadavg()[0]:.2f}")
    recs = load_dataset(args.data)
    correct, wrong = correct_and_wrong(recs, args.vehicle)
    print(f"correct: r_s {correct.steering_ratio:.3f}, offset "
          f"{correct.steering_offset / DEG:.2f}°; wrong: C × 0.7, offset + 3°")
    firsts = []
    for seed in args.orders:
        drive, evaluation = split_drive(recs, seed)
        print(f"order {seed}: drive {sum(map(len, drive)) / ROWS_PER_MINUTE:.1f} min, "
              f"evaluation {sum(map(len, evaluation)) / ROWS_PER_MINUTE:.1f} min; correct "
              f"MAE {vmm2_mae_deg(correct, evaluation):.4f}°, wrong "
              f"{vmm2_mae_deg(wrong, evaluation):.4f}°")
        first, ratios, ad = minutes_to_target(drive, evaluation, correct, wrong, echo=print)
        firsts.append(first)
        print(f"order {seed}: within 10 % after {first} min; at the end "
              f"{ratios[-1]:.3f} × correct")
    print(f"minutes to within 10 % per order: {firsts}")
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
