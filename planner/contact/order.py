"""In which order the contact stage examines ranked candidates: object sets take turns, chunk
by chunk, until enough survive (see :mod:`planner.contact.stage`)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from planner.contact.check import ContactResult, check_contacts, merge
from planner.contact.surface import ContactParams, ContactView

CHUNK_FACTOR = 8
"""Each chunk examines this many times the survivors still missing: on the real scene about one
candidate in seven survives, and each chunk has a fixed cost of about 1.5 ms, so the default
(8 survivors) is reached in one chunk of 64."""
SET_TRIES = 24
"""Candidates of one object set that all fail before the rest of that set is skipped."""
INTERLEAVE_ROWS = 8192
"""Ranked rows whose object sets take turns in the contact stage (beyond, plain rank order):
enough to reach the second object set on bins with 10^5 kernel hits, and cheap to label."""


def rows_reached(max_candidates: int) -> int:
    """How many of the ranked rows, best first, the contact stage can reach: the interleaved
    head, then at most ``max_candidates`` examined beyond it (the rows after the head come in
    rank order, and no more than ``max_candidates`` rows are examined in all)."""
    return INTERLEAVE_ROWS + max_candidates


def interleaved_order(
    labels: np.ndarray, active: np.ndarray, horizon: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ranked rows (C,) reordered so that every set of objects gets its turn: among the first
    ``horizon`` rows, the best-ranked candidate of each set of cluster labels under its cups,
    then the second of each, and so on (ties in rank order); the rows beyond follow in rank
    order.

    ``labels``: (H, n) cluster label at each cup centre and ``active``: (H, n), for the first
    H <= C rows in ranked order; C = ``horizon`` or more. Whole sets fail together (two objects
    whose heights differ by more than the stroke, a pair split by a wall), so a plain ranked
    order can spend its whole budget on one of them while a lower-ranked one would seal.

    Returns the order (C,), each row's object set (C,) int64 (-1 beyond the first H rows) and
    its rank within its set (C,) int64 (beyond the first H rows: its rank).
    """
    h = labels.shape[0]
    if h == 0:
        rank = np.arange(horizon, dtype=np.int64)
        return rank, np.full(horizon, -1, np.int64), rank
    from planner.contact.loops import set_turns

    # One bit per label (mod 63: a collision only merges two sets' turns).
    head, group, within = set_turns(
        np.ascontiguousarray(labels, dtype=np.int64), np.ascontiguousarray(active, dtype=bool)
    )
    sets = np.concatenate([group, np.full(horizon - h, -1, np.int64)])
    rest = np.arange(h, horizon, dtype=np.int64)
    return np.concatenate([head, rest]), sets, np.concatenate([within, rest])


def check_in_order(
    rotations: np.ndarray,
    positions: np.ndarray,
    active: np.ndarray,
    order: np.ndarray,
    cup_positions: np.ndarray,
    view: ContactView,
    params: ContactParams,
    keep: int,
    max_candidates: int,
    sets: np.ndarray | None = None,
    within: np.ndarray | None = None,
) -> ContactResult:
    """:func:`check_contacts` on the rows ``order`` of C candidates, a chunk at a time, until
    ``keep`` survive or ``max_candidates`` have been examined (the rest are not reached).

    Each chunk is :data:`CHUNK_FACTOR` times what is still missing, at least 16.
    ``sets``, ``within``: (C,) object set of each row (-1: unknown) and its rank in the set,
    from :func:`interleaved_order`. After each chunk the sets take turns in proportion to how
    often their candidates passed so far (a weighted round robin: on the real scene one object
    passes 60 % and a pair 0 %); a set whose first :data:`SET_TRIES` candidates all failed is
    skipped from then on (its objects' heights differ by more than the stroke, or a wall
    stands between them). ``source`` of the result indexes the C input rows; survivors come
    in the examined order.
    """
    parts: list[ContactResult] = []
    done, have, skipped = 0, 0, 0
    todo = np.asarray(order, np.int64)
    n_sets = int(sets.max()) + 1 if sets is not None and sets.size else 0
    tried = np.zeros(n_sets, np.int64)
    passed = np.zeros(n_sets, np.int64)
    while todo.size and done < max_candidates and have < keep:
        size = min(max(16, CHUNK_FACTOR * (keep - have)), todo.size, max_candidates - done)
        rows, todo = todo[:size], todo[size:]
        res = check_contacts(
            rotations[rows], positions[rows], active[rows], cup_positions, view, params
        )
        parts.append(replace(res, source=rows[res.source]))
        done += size
        have += res.count
        if n_sets and sets is not None:
            known = sets[rows] >= 0
            np.add.at(tried, sets[rows][known], 1)
            ok = sets[rows[res.source]]
            np.add.at(passed, ok[ok >= 0], 1)
            dead = (tried >= SET_TRIES) & (passed == 0)
            drop = (sets[todo] >= 0) & dead[np.maximum(sets[todo], 0)]
            skipped += int(np.count_nonzero(drop))
            todo = todo[~drop]
            if within is not None and todo.size:
                rate = (passed + 1.0) / (tried + 2.0)
                st = sets[todo]
                turn = within[todo] / np.where(st >= 0, rate[np.maximum(st, 0)], 0.5)
                todo = todo[np.lexsort((todo, turn))]
    out = merge(parts, active.shape[1], done)
    if skipped:
        out = replace(out, removed={**out.removed, "object set failed throughout": skipped})
    return out
