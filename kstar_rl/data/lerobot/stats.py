"""Feature statistics as LeRobot keeps them: per episode (``stats/<feature>/<stat>`` columns of
``meta/episodes``) and for the dataset (``meta/stats.json``).

Each statistic is min, max, mean, std, count and the quantiles q01, q10, q50, q90, q99. Vectors
give one value per element (shape ``[n]``, a scalar feature ``[1]``); cameras one per channel in
[0, 1] (shape ``[3, 1, 1]``); ``count`` is ``[1]``. The dataset's statistics pool the episodes'
as LeRobot's writer pools them when it appends one: count-weighted means, the parallel variance,
quantiles as count-weighted means of the episodes' quantiles. Our quantiles are exact within an
episode (LeRobot estimates them from a histogram), and cameras use every frame (LeRobot samples).
"""

from __future__ import annotations

import numpy as np

QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
STATISTICS = ("min", "max", "mean", "std", "count", *QUANTILES)


def episode_statistics(values: np.ndarray, image: bool = False) -> dict[str, np.ndarray]:
    """One episode's statistics of one feature: ``values`` is ``[T]`` or ``[T, n]`` numbers,
    or ``[T, H, W, 3]`` uint8 frames when ``image``."""
    x = np.asarray(values, dtype=np.float64)
    if image:
        if x.ndim != 4 or x.shape[-1] != 3:
            raise ValueError(f"camera statistics need [T, H, W, 3] frames, got {x.shape}")
        x = x.reshape(-1, 3) / 255.0
    else:
        x = x.reshape(len(x), -1)
    shape = (3, 1, 1) if image else (x.shape[1],)
    out = {
        "min": x.min(0),
        "max": x.max(0),
        "mean": x.mean(0),
        "std": x.std(0),
        **{name: np.quantile(x, q, axis=0) for name, q in QUANTILES.items()},
    }
    out = {name: value.reshape(shape) for name, value in out.items()}
    out["count"] = np.array([len(values)], dtype=np.int64)
    return {name: out[name] for name in STATISTICS}


def pooled_statistics(episodes: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The statistics of several episodes of one feature, from theirs alone."""
    if not episodes:
        raise ValueError("pooled_statistics needs at least one episode's statistics")
    counts = np.array([int(e["count"][0]) for e in episodes], dtype=np.float64)
    total = counts.sum()
    weights = (counts / total).reshape(-1, *([1] * np.ndim(episodes[0]["mean"])))

    def stack(name: str) -> np.ndarray:
        return np.stack([e[name] for e in episodes])

    mean = (stack("mean") * weights).sum(0)
    variance = ((stack("std") ** 2 + (stack("mean") - mean) ** 2) * weights).sum(0)
    out = {
        "min": stack("min").min(0),
        "max": stack("max").max(0),
        "mean": mean,
        "std": np.sqrt(variance),
        "count": np.array([int(total)], dtype=np.int64),
        **{name: (stack(name) * weights).sum(0) for name in QUANTILES},
    }
    return {name: out[name] for name in STATISTICS}


def as_lists(statistics: dict[str, np.ndarray]) -> dict[str, list]:
    """JSON and parquet form: nested lists of floats (``count`` of ints)."""
    return {
        name: value.astype(np.int64 if name == "count" else np.float64).tolist()
        for name, value in statistics.items()
    }
