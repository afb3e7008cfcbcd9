"""Where episodes start: Reference State Initialisation at a uniformly drawn frame (PBHC),
or BeyondMimic's adaptive sampling, which draws start frames more often from the parts of
the clip where episodes fail.

Adaptive sampling (BeyondMimic, Liao et al. 2025, Sec. III-F): the clip is cut into bins
of ``bin_seconds``; every control step the failures of that step (terminations, not
time-outs) are counted by the bin of the frame they happened at, and an exponential
average with rate ``alpha`` per step keeps a failure profile. A start bin is drawn from

    p_b = u * n_b / n + (1 - u) * sum_k w_k f_(b+k) / sum_b' sum_k w_k f_(b'+k)

(``u`` = ``uniform_ratio``, ``n_b`` the frames of bin b, ``w_k`` proportional to
``kernel_decay**k`` for k < ``kernel_size``), then a frame uniformly inside the bin. The
kernel looks ahead (non-causal, as BeyondMimic's): a failure in bin b also raises bin b-1,
so some episodes start early enough to prepare for the hard part, not inside it.

Two deliberate differences from BeyondMimic's defaults, for tens of worlds instead of
thousands: the failure profile is normalised before the uniform share is mixed in (so the
share is exactly ``u`` whatever the failure rate; BeyondMimic adds ``u / B`` to raw
averaged counts, which with 4096 worlds leaves almost nothing uniform), and the kernel
reaches one bin ahead (``kernel_size`` 2; BeyondMimic's default 1 keeps starts inside the
failing second, which with one-second bins can begin after the cause of the fall).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class AdaptiveSamplingConfig:
    bin_seconds: float = 1.0  # BeyondMimic's bin length
    uniform_ratio: float = 0.1  # BeyondMimic's
    alpha: float = 0.001  # per control step, BeyondMimic's
    kernel_size: int = 2  # bins of look-ahead, this one included (BeyondMimic: 1)
    kernel_decay: float = 0.8  # BeyondMimic's


class StartSampler:
    """Start frames in ``[0, last_start]``; ``record`` the frames at which episodes failed
    every control step (an empty array on a step without failures). ``config`` None: uniform
    RSI (``rng.integers(0, last_start + 1)``, exactly the draw the env has always made)."""

    def __init__(
        self,
        last_start: int,
        control_hz: float,
        config: AdaptiveSamplingConfig | None = None,
        rng: np.random.Generator | None = None,
    ):
        self.last_start = max(int(last_start), 0)
        self.config = config
        self.rng = rng if rng is not None else np.random.default_rng()
        frames = self.last_start + 1
        self.bin_frames = max(int(round((config.bin_seconds if config else 1.0) * control_hz)), 1)
        self.num_bins = -(-frames // self.bin_frames)
        starts = np.arange(self.num_bins) * self.bin_frames
        self.bin_sizes = np.minimum(starts + self.bin_frames, frames) - starts
        self.failures = np.zeros(self.num_bins)  # the averaged failure profile, counts per step

    @property
    def adaptive(self) -> bool:
        return self.config is not None

    def bin_of(self, frames: np.ndarray) -> np.ndarray:
        return np.minimum(np.asarray(frames, dtype=int) // self.bin_frames, self.num_bins - 1)

    def record(self, failed_frames: np.ndarray) -> None:
        if not self.adaptive:
            return
        counts = np.bincount(self.bin_of(failed_frames), minlength=self.num_bins)[: self.num_bins]
        a = self.config.alpha
        self.failures = a * counts + (1.0 - a) * self.failures

    def probabilities(self) -> np.ndarray:
        """(bins,): the distribution start bins are drawn from now."""
        uniform = self.bin_sizes / self.bin_sizes.sum()
        if not self.adaptive or self.failures.sum() <= 0.0:
            return uniform
        c = self.config
        kernel = c.kernel_decay ** np.arange(c.kernel_size)
        padded = np.concatenate([self.failures, np.full(c.kernel_size - 1, self.failures[-1])])
        smoothed = np.convolve(padded, kernel[::-1], mode="valid")  # sum_k w_k f_(b+k)
        return c.uniform_ratio * uniform + (1.0 - c.uniform_ratio) * smoothed / smoothed.sum()

    def sample(self) -> int:
        if not self.adaptive:
            return int(self.rng.integers(0, self.last_start + 1))
        b = int(self.rng.choice(self.num_bins, p=self.probabilities()))
        return int(b * self.bin_frames + self.rng.integers(0, self.bin_sizes[b]))

    def state_dict(self) -> dict:
        return {"failures": self.failures.tolist()}

    def load_state_dict(self, state: dict) -> None:
        failures = np.asarray(state["failures"], dtype=float)
        if failures.shape != self.failures.shape:
            raise ValueError(f"start sampler: {failures.size} bins saved, this clip has {self.num_bins}")
        self.failures = failures


# progress.csv: where episode starts are drawn from (rl.sampling): the phase of the middle of
# the most likely start bin, that bin's probability, and the distribution's entropy relative
# to uniform over the bins (1: uniform)
START_COLUMNS = ("start/top_phase", "start/top_share", "start/entropy")


def start_distribution_row(p: np.ndarray) -> dict[str, float]:
    top = int(np.argmax(p))
    entropy = -float(np.sum(p[p > 0] * np.log(p[p > 0]))) / np.log(len(p)) if len(p) > 1 else 1.0
    return {
        "start/top_phase": round((top + 0.5) / len(p), 3),
        "start/top_share": round(float(p[top]), 4),
        "start/entropy": round(entropy, 4),
    }
