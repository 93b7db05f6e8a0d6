"""Slow, obviously correct shade cues (:func:`prinet.models.shade.shade_cues`): one crop, channel and pixel at a time."""

import math
import statistics


def view_cues_loop(view):
    """One view (3, H, W) as nested lists in [0, 1] -> (ratios [channel][darkest 3x3, darkest 5 %], log sky [channel])."""
    C, H, W = len(view), len(view[0]), len(view[0][0])
    missing = [[all(view[c][i][j] <= 0 for c in range(C)) for j in range(W)] for i in range(H)]
    eh, ew = max(1, H // 10), max(1, W // 10)
    ring = [[not (eh <= i < H - eh and ew <= j < W - ew) for j in range(W)] for i in range(H)]
    ratios, log_sky = [], []
    for c in range(C):
        sky_px = [view[c][i][j] for i in range(H) for j in range(W) if ring[i][j] and not missing[i][j]]
        if not sky_px:
            sky_px = [view[c][i][j] for i in range(H) for j in range(W) if not missing[i][j]]
        sky = statistics.median(sky_px) if sky_px else None
        if sky is None:
            ratios.append([math.nan, math.nan])
            log_sky.append(math.nan)
            continue
        level = [[sky if missing[i][j] else view[c][i][j] for j in range(W)] for i in range(H)]
        qh, qw = H // 4, W // 4
        rows, cols = range(qh, H - qh), range(qw, W - qw)
        means = [
            sum(level[i + a][j + b] for a in (-1, 0, 1) for b in (-1, 0, 1)) / 9
            for i in rows[1:-1]
            for j in cols[1:-1]
        ]
        centre = sorted(level[i][j] for i in rows for j in cols)
        k = max(1, int(0.05 * len(centre)))
        floor = 0.5 / 255
        ls = math.log(max(sky, floor))
        ratios.append([math.log(max(min(means), floor)) - ls, math.log(max(sum(centre[:k]) / k, floor)) - ls])
        log_sky.append(ls)
    return ratios, log_sky


def shade_cues_loop(left, right, angle):
    """One crop pair and its box's angle -> (features [6]: r, g, b x darkest 3x3, 5 %; covariates [3])."""
    (rl, sl), (rr, sr) = view_cues_loop(left), view_cues_loop(right)
    features = [(rl[c][k] + rr[c][k]) / 2 for c in range(3) for k in range(2)]
    sky = [(sl[c] + sr[c]) / 2 for c in range(3)]
    log_angle = math.log(angle) if angle > 0 else math.nan
    return features, [log_angle, sky[0] - sky[2], sky[1] - sky[2]]
