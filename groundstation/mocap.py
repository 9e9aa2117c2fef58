"""The mocap process, simulated source: rigid-body frames of the pursuer (body id 1) from the vehicle's true
state at the mocap rate, with position and attitude noise, a latency (the frame is stamped with its capture
time and published latency_s later) and dropouts, all from [groundstation] in params.toml unless overridden.
`--dropout-at S --dropout-s D` injects one outage S seconds after start, and SIGUSR2 one from the moment it
arrives (the launcher's `--inject mocap-dropout@T`). The replay and NatNet sources
publish the same NC_MOCAP type.
"""

from __future__ import annotations

import argparse
import signal
import time
import typing

import numpy as np

from netcatch import params as params_mod
from netcatch.groundstation import process

PURSUER_BODY_ID = 1


def noisy_quaternion(q: np.ndarray, sigma_rad: float, rng: np.random.Generator) -> np.ndarray:
    """q composed with a small random rotation (rotation vector ~ N(0, sigma^2) per axis), w >= 0."""
    if sigma_rad <= 0.0:
        return q
    r = rng.normal(0.0, sigma_rad, 3)
    angle = float(np.linalg.norm(r))
    dq = np.concatenate([[np.cos(0.5 * angle)], np.sinc(0.5 * angle / np.pi) * 0.5 * r])
    w0, x0, y0, z0 = q
    w1, x1, y1, z1 = dq
    out = np.array([w0 * w1 - x0 * x1 - y0 * y1 - z0 * z1, w0 * x1 + x0 * w1 + y0 * z1 - z0 * y1,
                    w0 * y1 - x0 * z1 + y0 * w1 + z0 * x1, w0 * z1 + x0 * y1 - y0 * x1 + z0 * w1])
    out /= np.linalg.norm(out)
    return -out if out[0] < 0 else out


class MocapProcess(process.Process):
    name = "mocap"

    def __init__(self, args: argparse.Namespace) -> None:
        super().__init__(args.lcm_url)
        g = params_mod.load(args.params).groundstation
        self.position_noise_m = g.mocap_position_noise_m if args.position_noise_m is None else args.position_noise_m
        self.attitude_noise_rad = g.mocap_attitude_noise_rad
        self.latency_s = g.mocap_latency_s if args.latency_s is None else args.latency_s
        self.dropout_probability = g.mocap_dropout_probability if args.dropout_probability is None \
            else args.dropout_probability
        for name in ("position_noise_m", "latency_s", "dropout_probability"):
            if not 0.0 <= getattr(self, name) < (1.0 if name == "dropout_probability" else 10.0):
                raise ValueError(f"--{name.replace('_', '-')} {getattr(self, name)} is out of range")
        self.outage = None if args.dropout_at is None else (args.dropout_at, args.dropout_at + args.dropout_s)
        self.dropout_s = args.dropout_s
        signal.signal(signal.SIGUSR2, lambda *_: self.start_outage())
        self.rng = np.random.default_rng(args.seed)
        self.frame_number = 0
        self.frames_published = self.frames_dropped = 0
        self.t0 = time.monotonic()
        self.detail = "waiting for the vehicle"
        self.on("NC_VEHICLE_TRUTH", self.on_truth)

    def start_outage(self) -> None:
        now = time.monotonic() - self.t0
        self.outage = (now, now + self.dropout_s)
        self.detail = f"injected outage of {self.dropout_s} s"

    def on_truth(self, truth: typing.Any) -> None:
        self.frame_number += 1
        since_start = time.monotonic() - self.t0
        in_outage = self.outage is not None and self.outage[0] <= since_start < self.outage[1]
        if in_outage or self.rng.random() < self.dropout_probability:
            self.frames_dropped += 1
            return
        position = np.asarray(truth.position_m) + self.rng.normal(0.0, self.position_noise_m, 3) \
            if self.position_noise_m > 0 else np.asarray(truth.position_m)
        q = noisy_quaternion(np.asarray(truth.quaternion_wxyz, np.float64), self.attitude_noise_rad, self.rng)
        frame = self.nclcm.mocap_frame_t()
        frame.utime = truth.utime  # capture time
        frame.frame_number, frame.latency_s, frame.num_bodies = self.frame_number, self.latency_s, 1
        frame.body_id, frame.position_m, frame.quaternion_wxyz = [PURSUER_BODY_ID], [list(position)], [list(q)]
        frame.tracking_valid = [bool(np.all(np.isfinite(position)))]
        self.send_later(truth.utime + round(self.latency_s * 1e6), frame)
        self.poll(0.0)

    def poll(self, now_s: float) -> None:
        for frame in self.due():
            frame.seq = self.frames_published
            self.publish("NC_MOCAP", frame)
            self.frames_published += 1
            self.detail = f"{self.frames_published} frames, {self.frames_dropped} dropped"

    def stats(self) -> dict[str, typing.Any]:
        return {"frames_published": self.frames_published, "frames_dropped": self.frames_dropped}


def main(argv: list[str] | None = None) -> int:
    parser = process.base_parser(__doc__.splitlines()[0])
    parser.add_argument("--position-noise-m", type=float, default=None)
    parser.add_argument("--latency-s", type=float, default=None)
    parser.add_argument("--dropout-probability", type=float, default=None)
    parser.add_argument("--dropout-at", type=float, default=None, metavar="S",
                        help="inject one outage S seconds after start")
    parser.add_argument("--dropout-s", type=float, default=0.2, metavar="D", help="its length (default 0.2 s)")
    parser.add_argument("--seed", type=int, default=0)
    return process.main_of(MocapProcess, parser, argv)


if __name__ == "__main__":
    raise SystemExit(main())
