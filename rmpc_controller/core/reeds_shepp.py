"""Shortest paths of the Reeds-Shepp car, for a batch of robots, in one compiled call.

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
goal to the start: 44 candidates. Lengths are in units of the radius and signed: a negative
segment is driven backward. ``test/core/test_reeds_shepp.py`` checks the lengths against
OMPL's ``ReedsSheppStateSpace`` and that every path ends at its goal.

The code is scalar (``math``) and runs compiled by numba when it is installed (``cache=True``,
beside the PDNN's kernel in what ``rmpc_compile`` prepares), else as plain Python: one call
per tick either way, so the controller's thread never gives up the interpreter in the middle
of a plan (a planner of a few hundred small numpy operations did, 30-fold slowing the tick of
the stack in one process).
"""

from __future__ import annotations

import math

import numpy as np

try:
    from numba import njit as _njit

    def compiled(f):
        """``f`` compiled by numba (cached on disk), or ``f`` itself without numba."""
        return _njit(cache=True, nogil=True, error_model='numpy')(f)
except ImportError:          # the planner then runs as plain Python
    def compiled(f):
        """``f`` compiled by numba (cached on disk), or ``f`` itself without numba."""
        return f

_compiled = compiled

__all__ = ['N_CANDIDATES', 'cache_dir', 'candidates', 'compile_planner', 'compiled', 'plan',
           'plan_one', 'sample', 'wrap']

_PI = math.pi
_HALF_PI = 0.5 * math.pi
_ZERO = 10.0 * 2.220446049250313e-16
_NONE = (False, 0.0, 0.0, 0.0)


@_compiled
def wrap(a):
    """Angle to (-pi, pi] (a float; compiled, for compiled callers)."""
    w = _PI - (_PI - a) % (2.0 * _PI)
    return w + 2.0 * _PI if w <= -_PI else w


@_compiled
def _tau_omega(u, v, xi, eta, phi):
    """First and last arc of the four-arc families (the paper's tau and omega)."""
    delta = wrap(u - v)
    a = math.sin(u) - math.sin(delta)
    b = math.cos(u) - math.cos(delta) - 1.0
    t1 = math.atan2(eta * a - xi * b, xi * a + eta * b)
    t2 = 2.0 * (math.cos(delta) - math.cos(v) - math.cos(u)) + 3.0
    tau = wrap(t1 + _PI) if t2 < 0.0 else wrap(t1)
    return tau, wrap(tau - u + v - phi)


@_compiled
def _family(f, x, y, phi):
    """Family ``f`` (0..7, as _LETTERS) at goal (x, y, phi): (exists, t, u, v)."""
    if f == 0:                                   # 8.1: L+ S+ L+
        xi, eta = x - math.sin(phi), y - 1.0 + math.cos(phi)
        u, t = math.hypot(xi, eta), math.atan2(eta, xi)
        v = wrap(phi - t)
        return t >= -_ZERO and v >= -_ZERO, t, u, v
    if f == 1:                                   # 8.2: L+ S+ R+
        xi, eta = x + math.sin(phi), y - 1.0 - math.cos(phi)
        u1 = xi * xi + eta * eta
        if u1 < 4.0:
            return _NONE
        u = math.sqrt(u1 - 4.0)
        t = wrap(math.atan2(eta, xi) + math.atan2(2.0, u))
        v = wrap(t - phi)
        return t >= -_ZERO and v >= -_ZERO, t, u, v
    if f == 2:                                   # 8.3: L+ R- L (a typo in the paper)
        xi, eta = x - math.sin(phi), y - 1.0 + math.cos(phi)
        rho = math.hypot(xi, eta)
        if rho > 4.0:
            return _NONE
        u = -2.0 * math.asin(0.25 * rho)
        t = wrap(math.atan2(eta, xi) + 0.5 * u + _PI)
        v = wrap(phi - t + u)
        return t >= -_ZERO and u <= _ZERO, t, u, v
    if f == 3 or f == 4:
        xi, eta = x + math.sin(phi), y - 1.0 - math.cos(phi)
        if f == 3:                               # 8.7: L+ R+ L- R- (parts t, u, -u, v)
            rho = 0.25 * (2.0 + math.hypot(xi, eta))
            if rho > 1.0:
                return _NONE
            u = math.acos(rho)
            t, v = _tau_omega(u, -u, xi, eta, phi)
            return t >= -_ZERO and v <= _ZERO, t, u, v
        rho = (20.0 - xi * xi - eta * eta) / 16.0    # 8.8: L+ R- L- R+ (parts t, u, u, v)
        if rho < 0.0 or rho > 1.0:
            return _NONE
        u = -math.acos(rho)
        if u < -_HALF_PI:
            return _NONE
        t, v = _tau_omega(u, u, xi, eta, phi)
        return t >= -_ZERO and v >= -_ZERO, t, u, v
    if f == 5:                                   # 8.9: L+ R-(pi/2) S- L- (t, -pi/2, u, v)
        xi, eta = x - math.sin(phi), y - 1.0 + math.cos(phi)
        rho = math.hypot(xi, eta)
        if rho < 2.0:
            return _NONE
        r = math.sqrt(rho * rho - 4.0)
        u = 2.0 - r
        t = wrap(math.atan2(eta, xi) + math.atan2(r, -2.0))
        v = wrap(phi - _HALF_PI - t)
        return t >= -_ZERO and u <= _ZERO and v <= _ZERO, t, u, v
    xi, eta = x + math.sin(phi), y - 1.0 - math.cos(phi)
    rho = math.hypot(xi, eta)
    if rho < 2.0:
        return _NONE
    if f == 6:                                   # 8.10: L+ R-(pi/2) S- R- (t, -pi/2, u, v)
        t = math.atan2(xi, -eta)
        u = 2.0 - rho
        v = wrap(t + _HALF_PI - phi)
        return t >= -_ZERO and u <= _ZERO and v <= _ZERO, t, u, v
    u = 4.0 - math.sqrt(rho * rho - 4.0)         # 8.11: L+ R-(pi/2) S- L-(pi/2) R+
    if u > _ZERO:
        return _NONE
    t = wrap(math.atan2((4.0 - u) * xi - 2.0 * eta, -2.0 * xi + (u - 4.0) * eta))
    v = wrap(t - phi)
    return t >= -_ZERO and v >= -_ZERO, t, u, v


#: per family: its letters (+1 L, 0 S, -1 R), its parts (0 t, 1 u, 2 v, 3 -u, 4 -pi/2), its
#: number of segments, whether it has a backward word
_LETTERS = ((1, 0, 1, 0, 0), (1, 0, -1, 0, 0), (1, -1, 1, 0, 0), (1, -1, 1, -1, 0),
            (1, -1, 1, -1, 0), (1, -1, 0, 1, 0), (1, -1, 0, -1, 0), (1, -1, 0, 1, -1))
_PARTS = ((0, 1, 2, 0, 0), (0, 1, 2, 0, 0), (0, 1, 2, 0, 0), (0, 1, 3, 2, 0),
          (0, 1, 1, 2, 0), (0, 4, 1, 2, 0), (0, 4, 1, 2, 0), (0, 4, 1, 4, 2))
_SIZES = (3, 3, 3, 4, 4, 4, 4, 5)
_BACKWARD = (False, False, True, False, False, True, True, False)
#: the four images: signs of (x, y, phi) in the input, time flip, reflection
_IMAGES = ((1.0, 1.0, 1.0, False, False), (-1.0, 1.0, -1.0, True, False),
           (1.0, -1.0, -1.0, False, True), (-1.0, -1.0, 1.0, True, True))


def _make_table():
    """(family, backward, image) and the letters (K, 5) of each candidate."""
    recipe, letters = [], []
    for f in range(8):
        for back in (False, True) if _BACKWARD[f] else (False,):
            for i, (_, _, _, _, refl) in enumerate(_IMAGES):
                word = [-c if refl else c for c in _LETTERS[f][:_SIZES[f]]]
                if back:
                    word = word[::-1]
                recipe.append((f, int(back), i))
                letters.append(word + [0] * (5 - len(word)))
    return np.array(recipe, np.int64), np.array(letters, np.int64)


_RECIPE, _WORDS = _make_table()
_PART_INDEX = np.array(_PARTS, np.int64)
_SIZE = np.array(_SIZES, np.int64)
_IMAGE_SIGNS = np.array([m[:3] for m in _IMAGES])
_IMAGE_FLIP = np.array([m[3] for m in _IMAGES])
for _a in (_RECIPE, _WORDS, _PART_INDEX, _SIZE, _IMAGE_SIGNS, _IMAGE_FLIP):
    _a.setflags(write=False)
#: number of candidate words
N_CANDIDATES = len(_WORDS)


@_compiled
def _candidate(k, x, y, phi, out):
    """Write candidate k's signed parts into out (5,); return its length (inf: none)."""
    f, back, img = _RECIPE[k, 0], _RECIPE[k, 1], _RECIPE[k, 2]
    if back:
        c, s = math.cos(phi), math.sin(phi)
        x, y = x * c + y * s, x * s - y * c      # the goal seen back from the start
    ok, t, u, v = _family(f, _IMAGE_SIGNS[img, 0] * x, _IMAGE_SIGNS[img, 1] * y,
                          _IMAGE_SIGNS[img, 2] * phi)
    for i in range(5):
        out[i] = 0.0
    if not ok:
        return np.inf
    sign = -1.0 if _IMAGE_FLIP[img] else 1.0
    n = _SIZE[f]
    total = 0.0
    for i in range(n):
        p = _PART_INDEX[f, i]
        val = t if p == 0 else u if p == 1 else v if p == 2 else -u if p == 3 else -_HALF_PI
        j = n - 1 - i if back else i
        out[j] = sign * val
        total += abs(val)
    return total if math.isfinite(total) else np.inf


@_compiled
def _all_candidates(x, y, phi, parts, length):
    for b in range(x.shape[0]):
        for k in range(_RECIPE.shape[0]):
            length[k, b] = _candidate(k, x[b], y[b], phi[b], parts[k, :, b])


@_compiled
def _walk(letters, parts, s, out):
    """Pose (x, y, phi) after arc length s along one path into out (3,)."""
    px = py = ph = 0.0
    left = s
    for i in range(5):
        seg = parts[i]
        a = min(left, abs(seg))
        left -= a
        if seg < 0.0:
            a = -a
        k = letters[i]
        if k == 0:
            px += a * math.cos(ph)
            py += a * math.sin(ph)
        else:
            ph2 = ph + k * a
            px += (math.sin(ph2) - math.sin(ph)) / k
            py += (math.cos(ph) - math.cos(ph2)) / k
            ph = ph2
    out[0], out[1], out[2] = px, py, ph


@_compiled
def plan_one(x, y, phi, word, hysteresis, arc, parts, lens, poses):
    """One robot's :func:`plan`: (word taken, its length); its poses into ``poses`` (J, 3).

    ``parts`` (K, 5) and ``lens`` (K,) are scratch space. Compiled (with numba), so that
    compiled callers (``core.reference``) can plan without a call back into Python.
    """
    best = 0
    for k in range(_RECIPE.shape[0]):
        lens[k] = _candidate(k, x, y, phi, parts[k])
        if lens[k] < lens[best]:
            best = k
    if word < 0 or not lens[word] <= lens[best] + hysteresis:
        word = best
    for j in range(arc.shape[0]):
        _walk(_WORDS[word], parts[word], arc[j], poses[j])
    return word, lens[word]


@_compiled
def _plan(x, y, phi, word, hysteresis, arc, length_out, poses):
    """:func:`plan_one` for each robot (words kept with hysteresis, in place)."""
    parts = np.empty((_RECIPE.shape[0], 5))
    lens = np.empty(_RECIPE.shape[0])
    for b in range(x.shape[0]):
        word[b], length_out[b] = plan_one(x[b], y[b], phi[b], word[b], hysteresis, arc,
                                          parts, lens, poses[b])


def _goal_arrays(x, y, phi):
    return tuple(np.ascontiguousarray(np.asarray(a, float).reshape(-1)) for a in (x, y, phi))


def candidates(x, y, phi) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every candidate path from (0, 0, 0) to the goal (x, y, phi), radius 1.

    Parameters
    ----------
    x, y, phi : ndarray, shape (B,)
        Goal pose in the start's frame (positions in units of the turning radius) [rad].

    Returns
    -------
    letters : ndarray, shape (K, 5), int
        Curvature of each candidate's segments (+1 L, 0 S, -1 R; unused segments S of 0).
    parts : ndarray, shape (K, 5, B)
        Signed segment lengths (negative: backward) [radius].
    length : ndarray, shape (K, B)
        Total length sum |parts|; inf where the candidate does not exist.
    """
    x, y, phi = _goal_arrays(x, y, phi)
    parts = np.zeros((N_CANDIDATES, 5, x.shape[0]))
    length = np.empty((N_CANDIDATES, x.shape[0]))
    _all_candidates(x, y, phi, parts, length)
    return _WORDS, parts, length


def plan(x, y, phi, word: np.ndarray, hysteresis: float,
         arc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Plan each robot's path and sample it: :func:`plan_one` for a batch.

    The controller calls :func:`plan_one` from its own compiled tick (``core.reference``).

    Parameters
    ----------
    x, y, phi : ndarray, shape (B,)
        Goal pose in each robot's frame [radius, radius, rad].
    word : ndarray, shape (B,), int64
        The word of the last tick (-1: none); updated in place to the word taken, the
        shortest unless the last one is no longer than it plus ``hysteresis``.
    hysteresis : float
        [radius].
    arc : ndarray, shape (J,)
        Arc lengths at which to sample the path [radius].

    Returns
    -------
    length : ndarray, shape (B,)
        Length of the path taken [radius].
    poses : ndarray, shape (B, J, 3)
        (x, y, phi) along it in the robot's frame (phi not wrapped; the end beyond it).
    """
    x, y, phi = _goal_arrays(x, y, phi)
    arc = np.ascontiguousarray(arc, float)
    length = np.empty(x.shape[0])
    poses = np.empty((x.shape[0], arc.shape[0], 3))
    _plan(x, y, phi, word, float(hysteresis), arc, length, poses)
    return length, poses


def sample(letters: np.ndarray, parts: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Poses along paths (B, 5 letters and signed parts) at arc lengths s (J,): (B, J, 3)."""
    letters = np.ascontiguousarray(letters, np.int64).reshape(-1, 5)
    parts = np.ascontiguousarray(parts, float).reshape(-1, 5)
    s = np.asarray(s, float).reshape(-1)
    out = np.empty((parts.shape[0], s.shape[0], 3))
    for b in range(parts.shape[0]):
        for j in range(s.shape[0]):
            _walk(letters[b], parts[b], s[j], out[b, j])
    return out


def cache_dir() -> str | None:
    """Directory numba caches the planner's machine code in (None: no numba, no cache)."""
    return getattr(getattr(_plan, '_cache', None), '_cache_path', None)


def compile_planner() -> None:
    """Compile (or load from the cache) the planner: one plan of one robot."""
    plan([1.0], [0.5], [0.3], np.full(1, -1, np.int64), 0.0, np.array([0.1, 0.2]))
    candidates([1.0], [0.5], [0.3])
    sample(_WORDS[:1], np.zeros((1, 5)), [0.1])
