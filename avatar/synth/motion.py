"""Procedural motions on a rig: local axis-angle rotations [T,J,3] (canonical axes) and root translation [T,3].

Bend axes are derived from the rest joint positions so they stay anatomically plausible for any rest pose
(A-pose or T-pose): a rotation about axis(d, target) = normalize(d x target) swings a bone of rest
direction d toward `target`. Canonical frame: y up, the body faces +z, the subject's left is +x.

Motions (MOTIONS):
- "turn_and_bend": one full turn about the vertical axis over the sequence (the back is seen), while the
  elbows and knees bend and unbend (knees as a squat with the feet kept planted), the shoulders swing, the
  hips flex and the spine bends and twists. Everything is a smooth sinusoid of time; the seed jitters
  amplitudes and phases.
- "stand_still": the same with small amplitudes and no turn (StandStillParams).
- "fast_turn": the same with two turns and four bend cycles (FastTurnParams).
"""

from dataclasses import asdict, dataclass, fields

import numpy as np
import torch

from avatar.body import lbs as lbs_mod
from avatar.body import template as template_mod

UP = np.array([0.0, 1.0, 0.0])
FORWARD = np.array([0.0, 0.0, 1.0])


@dataclass
class Motion:
    """A motion sequence on one rig."""

    rotations: np.ndarray  # float32 [T,J,3] axis-angle local rotations, canonical axes, relative to rest
    translation: np.ndarray  # float32 [T,3] root translation in world (metres)


@dataclass
class TurnAndBendParams:
    """Parameters of "turn_and_bend" (angles in degrees)."""

    turns: float = 1.0
    """Number of full turns about the vertical axis over the sequence (1.0 = 360 degrees)."""
    bend_cycles: float = 2.0
    """Number of bend-and-unbend cycles of elbows and knees over the sequence."""
    elbow_deg: float = 90.0
    """Peak elbow flexion."""
    knee_deg: float = 70.0
    """Peak knee flexion (a squat: the hips flex by half of it and the ankles compensate)."""
    shoulder_flex_deg: float = 35.0
    """Peak forward swing of the upper arms."""
    shoulder_abduct_deg: float = 25.0
    """Peak sideways raise of the upper arms (keeps them off the torso)."""
    spine_bend_deg: float = 20.0
    """Peak forward bend of the whole spine (split over its joints)."""
    spine_twist_deg: float = 15.0
    """Peak twist of the whole spine about the vertical axis (split over its joints)."""
    jitter: float = 0.1
    """Relative seeded jitter of amplitudes; phases are jittered by up to jitter * 2 pi."""
    plant_feet: bool = True
    """Set the root translation so the midpoint of the ankles stays where it is at rest."""


@dataclass
class StandStillParams(TurnAndBendParams):
    """Parameters of "stand_still": a person standing almost still (a slight sway, small arm and knee
    movements), as in front of a wall; the same generator as "turn_and_bend" with small amplitudes."""

    turns: float = 0.0
    bend_cycles: float = 1.0
    elbow_deg: float = 6.0
    knee_deg: float = 4.0
    shoulder_flex_deg: float = 3.0
    shoulder_abduct_deg: float = 4.0
    spine_bend_deg: float = 2.0
    spine_twist_deg: float = 3.0


@dataclass
class FastTurnParams(TurnAndBendParams):
    """Parameters of "fast_turn": two full turns with four bend cycles over the sequence (large
    frame-to-frame motion, as a dancer's); the same generator as "turn_and_bend"."""

    turns: float = 2.0
    bend_cycles: float = 4.0


MOTION_PARAMS = {"turn_and_bend": TurnAndBendParams, "stand_still": StandStillParams, "fast_turn": FastTurnParams}


def motion_params(name: str, options: dict | None = None):
    """The parameter dataclass of motion `name`, with `options` (dict) overriding its defaults."""
    if name not in MOTION_PARAMS:
        raise ValueError(f"motion: unknown motion {name!r}; available: {sorted(MOTION_PARAMS)}")
    cls = MOTION_PARAMS[name]
    options = dict(options or {})
    allowed = {f.name for f in fields(cls)}
    unknown = sorted(set(options) - allowed)
    if unknown:
        raise ValueError(f"motion_params: unknown keys {unknown} for motion {name!r}; allowed: {sorted(allowed)}")
    return cls(**options)


# --- rig helpers ------------------------------------------------------------------------------------


def find_joint(rig, *names: str) -> int:
    """Index of the first of `names` the rig knows (semantic names, see avatar.body.template)."""
    for name in names:
        try:
            return int(template_mod.joint_index(rig, name))
        except (KeyError, ValueError, IndexError):
            continue
    raise ValueError(f"rig: none of the joints {list(names)} exist; joints: {list(rig.joint_names)[:20]} ...")


def root_index(rig) -> int:
    roots = np.flatnonzero(np.asarray(rig.parents) < 0)
    if len(roots) != 1:
        raise ValueError(f"rig: expected exactly one root joint (parent -1), found {len(roots)}")
    return int(roots[0])


def chain_between(rig, lower: int, upper: int) -> list[int]:
    """Joints on the parent chain strictly between `upper` and its ancestor `lower`, from lower to upper."""
    parents = np.asarray(rig.parents)
    chain, k = [], int(parents[upper])
    while k != lower:
        if k < 0:
            raise ValueError(f"rig: joint {rig.joint_names[lower]!r} is not an ancestor of {rig.joint_names[upper]!r}")
        chain.append(k)
        k = int(parents[k])
    return chain[::-1]


def spine_joints(rig) -> list[int]:
    """Spine joints: the chain from the pelvis to the neck, without those sitting at the pelvis (< 3 cm above)."""
    pelvis = find_joint(rig, "pelvis")
    neck = find_joint(rig, "neck", "head")
    rest = np.asarray(rig.rest_joints, dtype=np.float64)
    chain = chain_between(rig, root_index(rig), neck)
    chain = [j for j in chain if rest[j, 1] > rest[pelvis, 1] + 0.03]
    if not chain:
        raise ValueError("rig: no spine joint between the pelvis and the neck")
    return chain


def _unit(v: np.ndarray, what: str) -> np.ndarray:
    n = np.linalg.norm(v)
    if n < 1e-9:
        raise ValueError(f"rig: degenerate direction for {what}")
    return v / n


def bend_axis(d: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Unit axis whose positive rotation swings bone direction d [3] toward `target` [3]."""
    return _unit(np.cross(d, target), "a bend axis (bone parallel to its bend target)")


@dataclass
class Limb:
    """One limb: the three joints (upper, middle, end) and its rest bone directions."""

    upper: int
    middle: int
    end: int
    upper_dir: np.ndarray  # [3] rest direction upper -> middle
    lower_dir: np.ndarray  # [3] rest direction middle -> end


def limb(rig, side: str, kind: str) -> Limb:
    """side "l"/"r", kind "arm" (shoulder, elbow, wrist) or "leg" (hip, knee, ankle)."""
    names = {"arm": ("shoulder", "elbow", ("wrist", "hand")), "leg": ("hip", "knee", ("ankle", "foot"))}[kind]
    a = find_joint(rig, f"{side}_{names[0]}")
    b = find_joint(rig, f"{side}_{names[1]}")
    c = find_joint(rig, *(f"{side}_{n}" for n in names[2]))
    rest = np.asarray(rig.rest_joints, dtype=np.float64)
    return Limb(a, b, c, _unit(rest[b] - rest[a], f"{side} {kind}"), _unit(rest[c] - rest[b], f"{side} {kind}"))


def elbow_axis(arm: Limb) -> np.ndarray:
    """Flexion axis of the elbow: normal of the arm's rest plane when it is bent, else swings the forearm forward.

    Perpendicular to the upper arm either way; positive = flexion.
    """
    n = np.cross(arm.upper_dir, arm.lower_dir)
    if np.linalg.norm(n) > 0.2:  # rest elbow visibly bent: keep its plane (positive angle bends further)
        return n / np.linalg.norm(n)
    return bend_axis(arm.upper_dir, FORWARD)


def knee_axis(leg: Limb) -> np.ndarray:
    """Flexion axis of the knee (the shin swings backward); positive = flexion."""
    return bend_axis(leg.lower_dir, -FORWARD)


# --- motions ----------------------------------------------------------------------------------------


def _wave(u: np.ndarray, cycles: float, phase: float) -> np.ndarray:
    """0 -> 1 -> 0 smooth bend profile, cycles over u in [0, 1]: [T]."""
    return 0.5 * (1.0 - np.cos(2.0 * np.pi * cycles * u + phase))


def turn_and_bend(rig, n_frames: int, seed: int, params: TurnAndBendParams | None = None) -> Motion:
    """Full turn about +y while elbows and knees bend; see the module docstring. Returns a Motion (T = n_frames)."""
    p = params or TurnAndBendParams()
    if n_frames < 2:
        raise ValueError(f"turn_and_bend: n_frames must be >= 2, got {n_frames}")
    rng = np.random.default_rng([int(seed), 0x6D6F74])  # "mot": motion stream of this seed
    J = len(rig.joint_names)
    T = int(n_frames)
    u = np.arange(T, dtype=np.float64) / (T - 1)  # [T] in [0, 1]
    rad = np.pi / 180.0
    amp = lambda: 1.0 + p.jitter * rng.uniform(-1.0, 1.0)  # noqa: E731
    phs = lambda: p.jitter * 2.0 * np.pi * rng.uniform(-1.0, 1.0)  # noqa: E731
    rot = np.zeros((T, J, 3))

    # Root: the turn (canonical axis-angle, |angle| <= pi, wrapped).
    yaw = 2.0 * np.pi * p.turns * u  # [T]
    yaw = np.arctan2(np.sin(yaw), np.cos(yaw))
    rot[:, root_index(rig), :] = yaw[:, None] * UP

    # Arms: elbows bend (left and right out of phase by a quarter cycle), shoulders swing and raise.
    for side, base in (("l", 0.0), ("r", 0.5 * np.pi)):
        arm = limb(rig, side, "arm")
        bend = _wave(u, p.bend_cycles, base + phs())  # [T]
        rot[:, arm.middle] += (p.elbow_deg * rad * amp() * bend)[:, None] * elbow_axis(arm)
        flex = np.sin(2.0 * np.pi * p.bend_cycles * 0.5 * u + base + phs())  # slower, forward and back
        abduct = _wave(u, p.bend_cycles, base + 0.5 * np.pi + phs())
        rot[:, arm.upper] += (p.shoulder_flex_deg * rad * amp() * flex)[:, None] * bend_axis(arm.upper_dir, FORWARD)
        rot[:, arm.upper] += (p.shoulder_abduct_deg * rad * amp() * abduct)[:, None] * bend_axis(arm.upper_dir, UP)

    # Legs: a squat. Knee k, hip flexion k/2 (feet stay under the hips), ankle -(k - k/2) keeps feet flat.
    squat = _wave(u, p.bend_cycles, phs())  # [T], shared so the feet stay planted
    for side in ("l", "r"):
        leg = limb(rig, side, "leg")
        k = p.knee_deg * rad * amp() * squat  # [T]
        hip_axis = bend_axis(leg.upper_dir, FORWARD)
        ka = knee_axis(leg)
        rot[:, leg.upper] += (0.5 * k)[:, None] * hip_axis
        rot[:, leg.middle] += k[:, None] * ka
        rot[:, leg.end] += (-0.5 * k)[:, None] * ka

    # Spine: forward bend with the squat (balance), twist at another rate; split evenly over its joints.
    spine = spine_joints(rig)
    bend = p.spine_bend_deg * rad * amp() * _wave(u, p.bend_cycles, phs())  # [T]
    twist = p.spine_twist_deg * rad * amp() * np.sin(2.0 * np.pi * 1.5 * u + phs())  # [T]
    lateral = bend_axis(UP, FORWARD)  # +x: bends the torso forward
    for j in spine:
        rot[:, j] += (bend / len(spine))[:, None] * lateral + (twist / len(spine))[:, None] * UP

    rot_t = torch.as_tensor(rot, dtype=torch.float64)
    trans = np.zeros((T, 3))
    if p.plant_feet:
        ankles = [limb(rig, s, "leg").end for s in ("l", "r")]
        rest = torch.as_tensor(np.asarray(rig.rest_joints), dtype=torch.float64)
        posed = lbs_mod.posed_joints(rot_t, torch.zeros(T, 3, dtype=torch.float64), rest, rig.parents)  # [T,J,3]
        trans = (rest[ankles].mean(0) - posed[:, ankles].mean(1)).numpy()  # [T,3]
    return Motion(rotations=rot.astype(np.float32), translation=trans.astype(np.float32))


MOTIONS = {"turn_and_bend": turn_and_bend, "stand_still": turn_and_bend, "fast_turn": turn_and_bend}


def make_motion(name: str, rig, n_frames: int, seed: int, options: dict | None = None) -> Motion:
    """Motion `name` on `rig` with parameters from `options` (see MOTION_PARAMS); deterministic in seed."""
    params = motion_params(name, options)
    return MOTIONS[name](rig, n_frames, seed, params)


def params_dict(name: str, options: dict | None = None) -> dict:
    """The full, resolved parameter dict of a motion (for provenance)."""
    return asdict(motion_params(name, options))
