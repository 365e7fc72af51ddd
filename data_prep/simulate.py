"""Seeded social-force crowd simulator: the embedded default data set.

Model
-----
Every person i is a disc of radius ``RADIUS_M`` with position x_i, velocity v_i and a desired speed
v0_i. Each integration step (``cfg.sim_dt_s``, semi-implicit Euler) applies the Helbing & Molnar
social force, vectorised over all pairs with numpy:

* driving force      (v0_i e_i + c_i - v_i) / tau,           tau = ``TAU_S`` (0.5 s)
  e_i is the unit direction to the goal; c_i is the group cohesion term below (0 for individuals);
* pair repulsion     A exp((r_ij - d_ij) / B) n_ij w(phi_ij),  A = ``REP_A``, B = ``REP_B_M``,
  r_ij = r_i + r_j, d_ij the distance, n_ij the unit normal from j to i, cut off beyond ``REP_CUTOFF_M``;
  members of one group repel each other with ``GROUP_REP_FACTOR`` times A;
  w = lambda + (1 - lambda)(1 + cos phi) / 2 the anisotropy (lambda = ``ANISO_LAMBDA``),
  phi the angle between i's walking direction and the direction to j;
* fluctuation        white noise of std ``NOISE_IND`` (individuals) / ``NOISE_GROUP`` (group members);
* group cohesion     c_i = K_COH (s_i - x_i), s_i = member i's formation slot around the group centroid
  (side by side, two abreast rows, or single file), so members keep together at one shared velocity.

The velocity magnitude is clipped to min(1.3 v0_i, ``V_MAX``) (V_MAX = 2.4 m/s < 2.5 m/s).

Scene kinds (class index order ``KINDS``)
-----------------------------------------
* ``structured``: everyone walks in groups of 2-5 that share a goal direction and a desired speed
  (per group ~ N(1.25, 0.12) m/s), in two or three lanes along one axis (opposite streams; some
  groups walk single file, queue-like). Groups enter at the lane's boundary and leave at the other side.
* ``chaotic``: individuals only; each enters at a random boundary point, walks to random interior
  waypoints at its own desired speed (U(0.4, 1.8) m/s), re-plans to a new waypoint at a random rate,
  and after each reached waypoint leaves through a random boundary point with probability ``P_EXIT``.
* ``mixed``: half the people (rounded down) are chaotic individuals, the rest walk in lane groups.

People are spawned just inside the boundary and removed when they leave the area ([0, area_m]^2), so
every track is one contiguous run; a replacement (an individual, or a new group once a whole group has
left) keeps the number present near ``cfg.n_people``. The initial population is placed part-way along
its paths and relaxed for ``WARMUP_S`` seconds before recording starts, so t = 0 is a steady state.

Output
------
``simulate(cfg)`` returns ``(tracks, kinds)``. ``tracks`` is the raw-track table, columns exactly
``["scene", "t", "id", "x", "y"]``: scene str ("sim_000", ...), t float64 seconds on the grid
k / cfg.rate_hz (k = 0 .. round(duration_s * rate_hz) - 1), id int64 (unique within a scene, numbered
in order of first appearance), x, y float64 metres; sorted by (scene, t, id), no duplicates, no NaN.
The state is recorded every round(1 / (rate_hz * sim_dt_s)) integration steps. ``kinds`` maps every
scene to its kind; scene i has kind ``KINDS[i % 3]``, and scene i is simulated with its own generator
``np.random.default_rng([cfg.seed, i])``, so a scene does not depend on the others.
"""
from __future__ import annotations

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from configs.schema import SimConfig
from export.robot.clustering import CONTEXT_CLASSES

KINDS = CONTEXT_CLASSES  # the simulator's scene kinds are the context classes, in their order
COLUMNS = ["scene", "t", "id", "x", "y"]

# social force
TAU_S = 0.5  # relaxation time of the driving force [s]
REP_A = 2.1  # repulsion strength [m/s^2]
REP_B_M = 0.3  # repulsion range [m]
RADIUS_M = 0.25  # body radius [m]
REP_CUTOFF_M = 4.0  # no repulsion beyond this distance [m]
ANISO_LAMBDA = 0.5  # anisotropy: weight of interactions from behind
GROUP_REP_FACTOR = 0.3  # repulsion between members of one group, relative to REP_A
V_MAX = 2.4  # hard speed limit [m/s]
NOISE_IND = 0.3  # fluctuation force std for individuals [m/s^2]
NOISE_GROUP = 0.1  # fluctuation force std for group members [m/s^2]

# groups and lanes
K_COH = 1.0  # cohesion gain: extra desired velocity per metre off the formation slot [1/s]
GROUP_SIZES = (2, 3, 4, 5)
GROUP_SPEED_MEAN = 1.25  # [m/s]
GROUP_SPEED_STD = 0.12  # [m/s]
MEMBER_SPEED_STD = 0.03  # member-to-member spread of the group's desired speed [m/s]
SPACING_ABREAST_M = 0.7  # slot spacing side by side [m]
SPACING_FILE_M = 0.8  # slot spacing in single file [m]
P_FILE = 0.3  # share of groups that walk in single file
LANE_JITTER_M = 0.5  # lateral spread of a group's path around its lane centre [m]

# chaotic individuals
IND_SPEED = (0.4, 1.8)  # desired speed range [m/s]
REPLAN_RATE_HZ = 0.05  # rate of random goal changes [1/s]
P_EXIT = 0.3  # chance of heading for an exit after reaching a waypoint
GOAL_MARGIN_M = 1.0  # waypoints lie this far inside the boundary [m]
GOAL_REACHED_M = 0.5  # a waypoint counts as reached within this distance [m]

WARMUP_S = 5.0  # unrecorded relaxation before t = 0 [s]
SPAWN_INSET_M = 0.05  # individuals appear this far inside the boundary [m]
GROUP_INSET_M = 0.3  # the rearmost member of a new group appears this far inside [m]


def _rot(e: np.ndarray, off: np.ndarray) -> np.ndarray:
    """Offsets in the group frame (forward, left) -> world, for forward unit vectors e (..., 2)."""
    left = np.stack([-e[..., 1], e[..., 0]], axis=-1)
    return off[..., :1] * e + off[..., 1:] * left


def _formation(size: int, file: bool) -> np.ndarray:
    """Slot offsets (forward, left) of a group, centred on zero."""
    j = np.arange(size, dtype=np.float64)
    if file:
        return np.stack([-(j - j.mean()) * SPACING_FILE_M, np.zeros(size)], axis=1)
    if size <= 3:
        return np.stack([np.zeros(size), (j - j.mean()) * SPACING_ABREAST_M], axis=1)
    rows = np.stack([-(j // 2), j % 2], axis=1).astype(np.float64)  # two abreast, front row first
    rows = rows * np.array([SPACING_FILE_M, SPACING_ABREAST_M])
    return rows - rows.mean(axis=0)


class _Crowd:
    """Fixed-capacity state arrays of one scene; a freed slot is reused by the next person."""

    def __init__(self, kind: str, cfg: SimConfig, rng: np.random.Generator):
        self.kind, self.cfg, self.rng = kind, cfg, rng
        self.L = float(cfg.area_m)
        n = int(cfg.n_people)
        self.n_ind_target = n if kind == "chaotic" else (n // 2 if kind == "mixed" else 0)
        self.n_grp_target = n - self.n_ind_target
        cap = n + 2 * max(GROUP_SIZES) + 4
        self.cap = cap
        self.pos = np.zeros((cap, 2))
        self.vel = np.zeros((cap, 2))
        self.goal = np.zeros((cap, 2))  # individuals' goal
        self.v0 = np.ones(cap)
        self.alive = np.zeros(cap, bool)
        self.group = np.full(cap, -1, np.int64)  # group slot, -1 for individuals
        self.slot = np.zeros((cap, 2))  # formation offset (forward, left)
        self.exiting = np.zeros(cap, bool)  # individual heading for an exit
        self.pid = np.full(cap, -1, np.int64)
        self.next_id = 0
        gcap = cap
        self.g_alive = np.zeros(gcap, bool)
        self.g_goal = np.zeros((gcap, 2))
        self.g_size = np.zeros(gcap, np.int64)  # size at spawn; counts until the whole group has left
        self.lanes = self._make_lanes() if self.n_grp_target > 0 else []

    # ------------------------------------------------------------------ layout
    def _make_lanes(self):
        """Lanes along one axis: (axis, centre, direction +-1)."""
        rng, L = self.rng, self.L
        axis = int(rng.integers(2))
        n_lanes = 2 if (self.kind == "mixed" or rng.random() < 0.6) else 3
        if n_lanes == 2:
            sep = rng.uniform(0.25, 0.4) * L
            centres = [L / 2 - sep / 2, L / 2 + sep / 2]
        else:
            sep = rng.uniform(0.22, 0.28) * L
            centres = [L / 2 - sep, L / 2, L / 2 + sep]
        first = 1 if rng.random() < 0.5 else -1
        return [(axis, c, first * (-1) ** k) for k, c in enumerate(centres)]

    def _boundary_point(self, inset: float) -> np.ndarray:
        rng, L = self.rng, self.L
        side, u = int(rng.integers(4)), rng.uniform(0.0, L)
        return np.array([(inset, u), (L - inset, u), (u, inset), (u, L - inset)][side])

    def _interior_point(self) -> np.ndarray:
        return self.rng.uniform(GOAL_MARGIN_M, self.L - GOAL_MARGIN_M, size=2)

    def _clearance(self, p: np.ndarray) -> float:
        if not self.alive.any():
            return np.inf
        return float(np.min(np.linalg.norm(self.pos[self.alive] - p, axis=1)))

    # ------------------------------------------------------------------ spawning
    def _free(self, k: int) -> np.ndarray:
        free = np.flatnonzero(~self.alive)
        if len(free) < k:  # cannot happen with the capacity above; grow defensively
            extra = k - len(free) + 4
            for name in ("pos", "vel", "goal", "slot"):
                setattr(self, name, np.concatenate([getattr(self, name), np.zeros((extra, 2))]))
            self.v0 = np.concatenate([self.v0, np.ones(extra)])
            self.alive = np.concatenate([self.alive, np.zeros(extra, bool)])
            self.group = np.concatenate([self.group, np.full(extra, -1, np.int64)])
            self.exiting = np.concatenate([self.exiting, np.zeros(extra, bool)])
            self.pid = np.concatenate([self.pid, np.full(extra, -1, np.int64)])
            self.cap += extra
            free = np.flatnonzero(~self.alive)
        return free[:k]

    def _new_ids(self, k: int) -> np.ndarray:
        ids = np.arange(self.next_id, self.next_id + k)
        self.next_id += k
        return ids

    def spawn_individual(self, initial: bool) -> None:
        rng = self.rng
        if initial:  # somewhere along its walk
            cands = [self._interior_point() for _ in range(12)]
        else:
            cands = [self._boundary_point(SPAWN_INSET_M) for _ in range(6)]
        p = max(cands, key=self._clearance)
        (i,) = self._free(1)
        self.pos[i] = p
        self.goal[i] = self._interior_point()
        self.v0[i] = rng.uniform(*IND_SPEED)
        e = self.goal[i] - p
        self.vel[i] = self.v0[i] * e / max(np.linalg.norm(e), 1e-9)
        self.alive[i], self.group[i], self.exiting[i] = True, -1, False
        self.pid[i] = self._new_ids(1)[0]

    def spawn_group(self, size: int, initial: bool) -> None:
        rng, L = self.rng, self.L
        file = rng.random() < P_FILE
        off = _formation(size, file)
        best = None
        for _ in range(8):
            axis, c, d = self.lanes[int(rng.integers(len(self.lanes)))]
            perp = c + rng.uniform(-LANE_JITTER_M, LANE_JITTER_M)
            depth = off[:, 0].max() - off[:, 0].min()
            along = rng.uniform(1.0, L - 1.0) if initial else (
                GROUP_INSET_M + depth / 2 if d > 0 else L - GROUP_INSET_M - depth / 2)
            centre = np.zeros(2)
            centre[axis], centre[1 - axis] = along, perp
            goal = np.zeros(2)
            goal[axis], goal[1 - axis] = (L + 2.0 if d > 0 else -2.0), perp
            e = np.zeros(2)
            e[axis] = d
            pts = centre + _rot(e, off)
            clear = min(self._clearance(q) for q in pts)
            if best is None or clear > best[0]:
                best = (clear, pts, goal, e)
        _, pts, goal, e = best
        g = int(np.flatnonzero(~self.g_alive)[0])
        self.g_alive[g], self.g_goal[g], self.g_size[g] = True, goal, size
        idx = self._free(size)
        speed = np.clip(rng.normal(GROUP_SPEED_MEAN, GROUP_SPEED_STD), 0.9, 1.6)
        self.pos[idx] = np.clip(pts, SPAWN_INSET_M, L - SPAWN_INSET_M)
        self.v0[idx] = speed + rng.normal(0.0, MEMBER_SPEED_STD, size)
        self.vel[idx] = self.v0[idx, None] * e
        self.slot[idx] = off
        self.alive[idx], self.group[idx], self.exiting[idx] = True, g, False
        self.pid[idx] = self._new_ids(size)

    def replenish(self, initial: bool = False) -> None:
        """Bring individuals and group people back up to their targets."""
        n_ind = int(np.sum(self.alive & (self.group < 0)))
        for _ in range(self.n_ind_target - n_ind):
            self.spawn_individual(initial)
        if self.n_grp_target > 0:
            # a group counts with its full size until its last member has left
            deficit = self.n_grp_target - int(self.g_size[self.g_alive].sum())
            while deficit >= 2 or (deficit == 1 and self.n_grp_target == 1):
                size = int(self.rng.choice(GROUP_SIZES))
                size = max(2, min(size, deficit + 1, self.n_grp_target + 1))
                self.spawn_group(size, initial)
                deficit -= size

    # ------------------------------------------------------------------ dynamics
    def step(self, dt: float) -> None:
        """One semi-implicit Euler step of everyone present (arrays compacted to the people alive)."""
        rng, L = self.rng, self.L
        idx = np.flatnonzero(self.alive)
        n = len(idx)
        if n == 0:
            return
        pos, vel, v0 = self.pos[idx], self.vel[idx], self.v0[idx]
        grp = self.group[idx]
        ing = grp >= 0

        # individuals: waypoints, random re-planning, exits
        ind = ~ing
        if ind.any():
            d = self.goal[idx] - pos
            walking = ind & ~self.exiting[idx]
            reached = walking & (d[:, 0] ** 2 + d[:, 1] ** 2 < GOAL_REACHED_M**2)
            replan = walking & (rng.random(n) < REPLAN_RATE_HZ * dt)
            for j in np.flatnonzero(reached | replan):
                i = idx[j]
                if reached[j] and rng.random() < P_EXIT:
                    self.exiting[i] = True
                    self.goal[i] = self._boundary_point(-1.0)  # 1 m beyond the boundary
                else:
                    self.goal[i] = self._interior_point()
                    if replan[j]:
                        self.v0[i] = v0[j] = rng.uniform(*IND_SPEED)

        # desired velocity: own goal (individuals) or the group's goal plus cohesion (members)
        e = self.goal[idx] - pos
        v_des_extra = np.zeros_like(pos)
        if ing.any():
            gi = grp[ing]
            ng = len(self.g_alive)
            inv = 1.0 / np.maximum(np.bincount(gi, minlength=ng), 1)
            p_g, s_g = pos[ing], self.slot[idx[ing]]
            cen = np.stack([np.bincount(gi, p_g[:, 0], ng), np.bincount(gi, p_g[:, 1], ng)], 1) * inv[:, None]
            som = np.stack([np.bincount(gi, s_g[:, 0], ng), np.bincount(gi, s_g[:, 1], ng)], 1) * inv[:, None]
            ge = self.g_goal - cen
            ge /= np.maximum(np.sqrt(np.sum(ge**2, axis=1, keepdims=True)), 1e-9)
            e[ing] = ge[gi]
            slot_pos = cen[gi] + _rot(ge[gi], s_g - som[gi])
            v_des_extra[ing] = K_COH * (slot_pos - p_g)
        e /= np.maximum(np.sqrt(np.sum(e**2, axis=1, keepdims=True)), 1e-9)
        force = (v0[:, None] * e + v_des_extra - vel) * (1.0 / TAU_S)

        # pair repulsion, vectorised over all pairs
        diff = pos[:, None, :] - pos[None, :, :]  # x_i - x_j
        dist = np.sqrt(np.sum(diff**2, axis=-1))
        dist[np.diag_indices(n)] = np.inf
        nrm = diff / np.maximum(dist, 1e-6)[..., None]
        mag = REP_A * np.exp((2 * RADIUS_M - dist) / REP_B_M)
        if ing.any():
            same = (grp[:, None] == grp[None, :]) & ing[:, None]
            mag[same] *= GROUP_REP_FACTOR
        mag[dist > REP_CUTOFF_M] = 0.0
        speed = np.sqrt(np.sum(vel**2, axis=1, keepdims=True))
        head = np.where(speed > 0.1, vel / np.maximum(speed, 1e-9), e)
        cos_phi = -np.einsum("ik,ijk->ij", head, nrm)  # heading of i vs direction to j
        mag *= ANISO_LAMBDA + (1 - ANISO_LAMBDA) * 0.5 * (1 + cos_phi)
        force += np.einsum("ij,ijk->ik", mag, nrm)

        force += np.where(ing, NOISE_GROUP, NOISE_IND)[:, None] * rng.standard_normal((n, 2))

        vel = vel + dt * force
        vmax = np.minimum(1.3 * v0, V_MAX)
        sp = np.sqrt(np.sum(vel**2, axis=1))
        vel *= np.minimum(1.0, vmax / np.maximum(sp, 1e-9))[:, None]
        pos = pos + dt * vel
        self.vel[idx], self.pos[idx] = vel, pos

        # leaving the area ends the track
        out = ((pos < 0.0) | (pos > L)).any(axis=1)
        if out.any():
            gone = idx[out]
            self.alive[gone] = False
            for g in np.unique(self.group[gone][self.group[gone] >= 0]):
                if not np.any(self.alive & (self.group == g)):
                    self.g_alive[g] = False
            self.group[gone] = -1
            self.vel[gone] = 0.0


def simulate_scene(kind: str, cfg: SimConfig, rng: np.random.Generator, scene: str) -> pd.DataFrame:
    """One scene of the given kind as a raw-track table (columns ``COLUMNS``), sorted by (t, id)."""
    if kind not in KINDS:
        raise ValueError(f"unknown scene kind {kind!r}; expected one of {KINDS}")
    dt = float(cfg.sim_dt_s)
    stride = max(1, int(round(1.0 / (cfg.rate_hz * dt))))
    n_frames = int(round(cfg.duration_s * cfg.rate_hz))
    warm = int(round(WARMUP_S / dt))
    crowd = _Crowd(kind, cfg, rng)
    crowd.replenish(initial=True)
    for _ in range(warm):
        crowd.step(dt)
        crowd.replenish()

    ks, ids, xs, ys = [], [], [], []
    for k in range(n_frames):
        a = np.flatnonzero(crowd.alive)
        ks.append(np.full(len(a), k))
        ids.append(crowd.pid[a].copy())
        xs.append(crowd.pos[a, 0].copy())
        ys.append(crowd.pos[a, 1].copy())
        if k < n_frames - 1:
            for _ in range(stride):
                crowd.step(dt)
                crowd.replenish()
    k = np.concatenate(ks)
    raw_id = np.concatenate(ids)
    # renumber ids 0.. in order of first appearance
    order = np.lexsort((raw_id, k))
    k, raw_id = k[order], raw_id[order]
    _, first = np.unique(raw_id, return_index=True)
    uniq_by_first = raw_id[np.sort(first)]
    remap = np.empty(raw_id.max() + 1 if len(raw_id) else 0, np.int64)
    remap[uniq_by_first] = np.arange(len(uniq_by_first))
    new_id = remap[raw_id]
    x, y = np.concatenate(xs)[order], np.concatenate(ys)[order]
    df = pd.DataFrame({
        "scene": [scene] * len(k),
        "t": k.astype(np.float64) / float(cfg.rate_hz),
        "id": new_id.astype(np.int64),
        "x": x.astype(np.float64),
        "y": y.astype(np.float64),
    })
    return df.sort_values(["t", "id"], kind="mergesort").reset_index(drop=True)


def simulate(cfg: SimConfig, progress: bool = False) -> tuple[pd.DataFrame, dict]:
    """Simulate ``cfg.n_scenes`` scenes; returns (tracks, kinds).

    tracks: the raw-track table, columns exactly ["scene", "t", "id", "x", "y"]: scene str ("sim_000"),
    t float seconds from the scene start on the grid k / cfg.rate_hz, id int64 (unique within a scene),
    x, y float64 metres; sorted by scene, t, id; no duplicate (scene, t, id); no NaN.
    kinds: {scene: kind name}. Scene i has kind KINDS[i % 3] (balanced) and its own generator
    np.random.default_rng([cfg.seed, i]).
    """
    width = max(3, len(str(max(cfg.n_scenes - 1, 0))))
    frames, kinds = [], {}
    for i in tqdm(range(int(cfg.n_scenes)), desc="simulate", unit="scene", disable=not progress, leave=False):
        name = f"sim_{i:0{width}d}"
        kind = KINDS[i % len(KINDS)]
        kinds[name] = kind
        frames.append(simulate_scene(kind, cfg, np.random.default_rng([cfg.seed, i]), name))
    if frames:
        tracks = pd.concat(frames, ignore_index=True)
    else:
        tracks = pd.DataFrame({"scene": pd.Series([], dtype=str), "t": np.zeros(0), "id": np.zeros(0, np.int64),
                               "x": np.zeros(0), "y": np.zeros(0)})
    tracks = tracks.sort_values(["scene", "t", "id"], kind="mergesort").reset_index(drop=True)
    return tracks[COLUMNS], kinds
