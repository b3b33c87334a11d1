"""Shortest paths of the Reeds-Shepp car, batched over robots (numpy only).

A car that drives at unit speed forward or backward and turns on circles of radius 1 reaches
a pose fastest along one of a finite set of *words* (Reeds & Shepp 1990): at most five
segments, each an arc to the left (L) or right (R) or a straight line (S), each driven forward
or backward (a change of direction is a cusp). With |v| <= v_max and |omega| <= omega_max as a
box, the same paths at full speed are time-optimal for the differential drive (the radius is
v_max / omega_max; Sussmann & Tang's convexified car: a spin in place is never faster).

The words come from eight closed-form families of the paper (its formulas 8.1-8.11) and their
images under the *time flip* (x, y, phi) -> (-x, y, -phi), which reverses the direction of
every segment, the *reflection* (x, y, phi) -> (x, -y, -phi), which swaps L and R, and, for
the families that are not their own reverse, the *backward* word, the family read from the
goal to the start. :func:`candidates` evaluates all 44 candidates at once for a batch of
poses; :func:`sample` walks a chosen path. Lengths are in units of the radius and signed: a
negative segment is driven backward. ``tests/core/test_reeds_shepp.py`` checks the lengths
against OMPL's ``ReedsSheppStateSpace`` and that every path ends at its goal.
"""

from __future__ import annotations

import functools
import math

import numpy as np

__all__ = ['N_CANDIDATES', 'candidates', 'sample', 'shortest']

_HALF_PI = 0.5 * math.pi
_ZERO = 10.0 * np.finfo(float).eps
#: curvature of a segment letter: L +1, S 0, R -1
L, S, R = 1, 0, -1


def _wrap(a: np.ndarray) -> np.ndarray:
    """Angle(s) to (-pi, pi]."""
    w = np.pi - np.mod(np.pi - a, 2.0 * np.pi)
    return np.where(w <= -np.pi, w + 2.0 * np.pi, w)


def _tau_omega(u, v, xi, eta, phi):
    """First and last arc of the four-arc families (the paper's tau and omega)."""
    delta = _wrap(u - v)
    a = np.sin(u) - np.sin(delta)
    b = np.cos(u) - np.cos(delta) - 1.0
    t1 = np.arctan2(eta * a - xi * b, xi * a + eta * b)
    t2 = 2.0 * (np.cos(delta) - np.cos(v) - np.cos(u)) + 3.0
    tau = _wrap(np.where(t2 < 0.0, t1 + np.pi, t1))
    return tau, _wrap(tau - u + v - phi)


# Each family: (x, y, phi) arrays -> (valid, t, u, v); the parts of the word are the pattern
# of _FAMILIES below. Invalid entries may hold anything (NaN included).

def _lsl(x, y, phi):                     # 8.1: L+ S+ L+
    u = np.hypot(x - np.sin(phi), y - 1.0 + np.cos(phi))
    t = np.arctan2(y - 1.0 + np.cos(phi), x - np.sin(phi))
    v = _wrap(phi - t)
    return (t >= -_ZERO) & (v >= -_ZERO), t, u, v


def _lsr(x, y, phi):                     # 8.2: L+ S+ R+
    xi, eta = x + np.sin(phi), y - 1.0 - np.cos(phi)
    u1 = xi * xi + eta * eta
    ok = u1 >= 4.0
    u = np.sqrt(np.where(ok, u1 - 4.0, 0.0))
    t = _wrap(np.arctan2(eta, xi) + np.arctan2(2.0, u))
    v = _wrap(t - phi)
    return ok & (t >= -_ZERO) & (v >= -_ZERO), t, u, v


def _lrl(x, y, phi):                     # 8.3: L+ R- L (the paper has a typo here)
    xi, eta = x - np.sin(phi), y - 1.0 + np.cos(phi)
    rho = np.hypot(xi, eta)
    ok = rho <= 4.0
    u = -2.0 * np.arcsin(np.minimum(0.25 * rho, 1.0))
    t = _wrap(np.arctan2(eta, xi) + 0.5 * u + np.pi)
    v = _wrap(phi - t + u)
    return ok & (t >= -_ZERO) & (u <= _ZERO), t, u, v


def _lrlr_a(x, y, phi):                  # 8.7: L+ R+ L- R- (parts t, u, -u, v)
    xi, eta = x + np.sin(phi), y - 1.0 - np.cos(phi)
    rho = 0.25 * (2.0 + np.hypot(xi, eta))
    ok = rho <= 1.0
    u = np.arccos(np.minimum(rho, 1.0))
    t, v = _tau_omega(u, -u, xi, eta, phi)
    return ok & (t >= -_ZERO) & (v <= _ZERO), t, u, v


def _lrlr_b(x, y, phi):                  # 8.8: L+ R- L- R+ (parts t, u, u, v)
    xi, eta = x + np.sin(phi), y - 1.0 - np.cos(phi)
    rho = (20.0 - xi * xi - eta * eta) / 16.0
    ok = (rho >= 0.0) & (rho <= 1.0)
    u = -np.arccos(np.clip(rho, 0.0, 1.0))
    ok &= u >= -_HALF_PI
    t, v = _tau_omega(u, u, xi, eta, phi)
    return ok & (t >= -_ZERO) & (v >= -_ZERO), t, u, v


def _lrsl(x, y, phi):                    # 8.9: L+ R-(pi/2) S- L- (parts t, -pi/2, u, v)
    xi, eta = x - np.sin(phi), y - 1.0 + np.cos(phi)
    rho = np.hypot(xi, eta)
    ok = rho >= 2.0
    r = np.sqrt(np.where(ok, rho * rho - 4.0, 0.0))
    u = 2.0 - r
    t = _wrap(np.arctan2(eta, xi) + np.arctan2(r, -2.0))
    v = _wrap(phi - _HALF_PI - t)
    return ok & (t >= -_ZERO) & (u <= _ZERO) & (v <= _ZERO), t, u, v


def _lrsr(x, y, phi):                    # 8.10: L+ R-(pi/2) S- R- (parts t, -pi/2, u, v)
    xi, eta = x + np.sin(phi), y - 1.0 - np.cos(phi)
    rho = np.hypot(-eta, xi)
    ok = rho >= 2.0
    t = np.arctan2(xi, -eta)
    u = 2.0 - rho
    v = _wrap(t + _HALF_PI - phi)
    return ok & (t >= -_ZERO) & (u <= _ZERO) & (v <= _ZERO), t, u, v


def _lrslr(x, y, phi):                   # 8.11: L+ R-(pi/2) S- L-(pi/2) R+ (typo in the paper)
    xi, eta = x + np.sin(phi), y - 1.0 - np.cos(phi)
    rho = np.hypot(xi, eta)
    ok = rho >= 2.0
    u = 4.0 - np.sqrt(np.where(ok, rho * rho - 4.0, 0.0))
    ok &= u <= _ZERO
    t = _wrap(np.arctan2((4.0 - u) * xi - 2.0 * eta, -2.0 * xi + (u - 4.0) * eta))
    v = _wrap(t - phi)
    return ok & (t >= -_ZERO) & (v >= -_ZERO), t, u, v


_H = 'h'   # a quarter turn in the pattern: -pi/2 (+pi/2 once time-flipped)
#: (family, its letters, its parts in terms of t, u, v, it has a backward word)
_FAMILIES = (
    (_lsl, (L, S, L), ('t', 'u', 'v'), False),
    (_lsr, (L, S, R), ('t', 'u', 'v'), False),
    (_lrl, (L, R, L), ('t', 'u', 'v'), True),
    (_lrlr_a, (L, R, L, R), ('t', 'u', '-u', 'v'), False),
    (_lrlr_b, (L, R, L, R), ('t', 'u', 'u', 'v'), False),
    (_lrsl, (L, R, S, L), ('t', _H, 'u', 'v'), True),
    (_lrsr, (L, R, S, R), ('t', _H, 'u', 'v'), True),
    (_lrslr, (L, R, S, L, R), ('t', _H, 'u', _H, 'v'), False),
)
#: the four images: (sign of x, of y, of phi in the input; time flip; reflection)
_IMAGES = ((1, 1, 1, False, False), (-1, 1, -1, True, False),
           (1, -1, -1, False, True), (-1, -1, 1, True, True))


_SOURCES = ('t', 'u', 'v', '-u', _H, '0')


@functools.lru_cache(maxsize=1)
def _table() -> tuple[np.ndarray, tuple]:
    """Letters (K, 5) of the candidates and, per family, how its images make them.

    Per family: (function, input signs (n, 3), backward (n,), the candidates' rows of the
    letters (n,), their parts as indices into _SOURCES (n, 5), their signs (n, 1, 1)).
    """
    letters, recipes = [], []
    for fam, lets, parts, backward in _FAMILIES:
        signs, backs, rows, src, flips = [], [], [], [], []
        for back in (False, True) if backward else (False,):
            for sx, sy, sp, flip, refl in _IMAGES:
                word = [-c if refl else c for c in lets]
                order = list(parts)
                if back:
                    word, order = word[::-1], order[::-1]
                signs.append((sx, sy, sp))
                backs.append(back)
                rows.append(len(letters))
                src.append([_SOURCES.index(p) for p in order] + [5] * (5 - len(order)))
                flips.append(-1.0 if flip else 1.0)
                letters.append(word + [S] * (5 - len(word)))
        recipes.append((fam, np.array(signs, float)[:, :, None], np.array(backs),
                        np.array(rows), np.array(src), np.array(flips)[:, None, None]))
    table = np.array(letters, dtype=np.int8)
    table.setflags(write=False)
    return table, tuple(recipes)


N_CANDIDATES = len(_table()[0])


def candidates(x, y, phi) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every candidate path from (0, 0, 0) to the goal (x, y, phi), radius 1.

    Parameters
    ----------
    x, y, phi : ndarray, shape (B,)
        Goal pose in the start's frame (positions in units of the turning radius) [rad].

    Returns
    -------
    letters : ndarray, shape (K, 5), int8
        Curvature of each candidate's segments (+1 L, 0 S, -1 R; unused segments S of 0).
    parts : ndarray, shape (K, 5, B)
        Signed segment lengths (negative: backward) [radius].
    length : ndarray, shape (K, B)
        Total length sum |parts|; inf where the candidate does not exist.
    """
    x, y, phi = (np.asarray(a, float).reshape(-1) for a in (x, y, phi))
    letters, recipes = _table()
    c, s = np.cos(phi), np.sin(phi)
    fwd = np.stack([x, y, phi])
    bwd = np.stack([x * c + y * s, x * s - y * c, phi])    # the goal seen back from the start
    zero = np.zeros_like(x)
    quarter = np.full_like(x, -_HALF_PI)
    parts = np.empty((len(letters), 5, x.shape[0]))
    length = np.empty((len(letters), x.shape[0]))
    with np.errstate(invalid='ignore', divide='ignore'):
        for fam, signs, backs, rows, src, flips in recipes:
            ins = signs * np.where(backs[:, None, None], bwd, fwd)      # (n, 3, B)
            ok, t, u, v = fam(ins[:, 0], ins[:, 1], ins[:, 2])
            n = t.shape[0]
            vals = np.stack([t, u, v, -u, np.broadcast_to(quarter, t.shape),
                             np.broadcast_to(zero, t.shape)])            # (6, n, B)
            seg = flips * vals[src, np.arange(n)[:, None]]               # (n, 5, B)
            ok &= np.isfinite(seg).all(axis=1)
            parts[rows] = np.where(ok[:, None], seg, 0.0)
            length[rows] = np.where(ok, np.abs(seg).sum(axis=1), np.inf)
    return letters, parts, length


def shortest(x, y, phi) -> tuple[np.ndarray, np.ndarray]:
    """Index (B,) and length (B,) of the shortest candidate of :func:`candidates`."""
    _, _, length = candidates(x, y, phi)
    k = np.argmin(length, axis=0)
    return k, length[k, np.arange(length.shape[1])]


def sample(letters: np.ndarray, parts: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Poses along paths at arc lengths ``s``, starting from (0, 0, 0).

    Parameters
    ----------
    letters : ndarray, shape (B, 5)
        Curvature of each robot's segments (+1, 0, -1).
    parts : ndarray, shape (B, 5)
        Signed segment lengths [radius].
    s : ndarray, shape (J,) or (B, J)
        Arc lengths travelled (>= 0); beyond the path's end the pose is its end.

    Returns
    -------
    ndarray, shape (B, J, 3)
        (x, y, phi) in the start's frame [radius, radius, rad] (phi not wrapped).
    """
    bsz = parts.shape[0]
    left = np.broadcast_to(np.asarray(s, float), (bsz, np.shape(s)[-1])).copy()
    px = np.zeros_like(left)
    py = np.zeros_like(left)
    ph = np.zeros_like(left)
    for i in range(parts.shape[1]):
        seg = parts[:, i:i + 1]
        a = np.minimum(left, np.abs(seg))
        left -= a
        a = np.where(seg < 0.0, -a, a)                    # signed distance on this segment
        k = letters[:, i:i + 1].astype(float)
        turn = k != 0.0
        ks = np.where(turn, k, 1.0)
        ph2 = ph + k * a
        px += np.where(turn, (np.sin(ph2) - np.sin(ph)) / ks, a * np.cos(ph))
        py += np.where(turn, (np.cos(ph) - np.cos(ph2)) / ks, a * np.sin(ph))
        ph = ph2
    return np.stack([px, py, ph], axis=-1)
