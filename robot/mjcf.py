"""Loading the MJCF and building (perturbed) nominal models from it."""

from __future__ import annotations

import functools
import sys
from collections.abc import Sequence
from pathlib import Path

import mujoco

from telerecon.assets import asset_path


def _warning(message: str) -> None:
    """MuJoCo's warnings (an unstable simulation, ...) as one stderr line each.

    MuJoCo's own handler also appends them to MUJOCO_LOG.TXT in the current
    directory: a run must leave no file behind it that it was not asked for.
    MjData.warning still counts every one.
    """
    print(f"telerecon: MuJoCo: {' '.join(message.split())}", file=sys.stderr)


mujoco.set_mju_user_warning(_warning)


def resolve_mjcf(name: str) -> Path:
    """A bundled asset name (``two_link_arm.xml``) or a path to a user's MJCF."""
    p = Path(name).expanduser()
    if p.is_file():
        return p
    bundled = asset_path(name)
    if bundled.is_file():
        return bundled
    raise FileNotFoundError(f"MJCF not found: {name}")


def load_spec(name: str) -> mujoco.MjSpec:
    """A fresh spec of the MJCF ``name`` (:func:`resolve_mjcf`), the caller's to change."""
    path = resolve_mjcf(name)
    st = path.stat()
    return _parsed(str(path), st.st_size, st.st_mtime_ns).copy()


@functools.lru_cache(maxsize=32)
def _parsed(path: str, size: int, mtime_ns: int) -> mujoco.MjSpec:
    # size and mtime_ns are the key only (an edited file is parsed again).  Every plant, every
    # nominal model and every logger parsed its file: 0.3 ms each, a copy of the parsed spec
    # 0.01 ms.  The cached spec is only ever copied, never changed nor compiled.
    return mujoco.MjSpec.from_string(Path(path).read_text())


def compile_model(spec: mujoco.MjSpec, gravity: float, dt: float) -> mujoco.MjModel:
    """Compile ``spec`` with gravity ``g`` (m/s^2, along -z) and time step ``dt`` (s)."""
    model = spec.compile()
    model.opt.gravity[:] = (0.0, 0.0, -gravity)
    model.opt.timestep = dt
    return model


def check_bodies(per_body: dict[str, float], names: set[str] | list[str]) -> None:
    """``nominal.body_mass_scale`` names only bodies of the arm (``ValueError`` if not,
    with the nearest name): a misspelt body would otherwise scale nothing, silently."""
    import difflib

    unknown = sorted(set(per_body) - set(names))
    if unknown:
        near = difflib.get_close_matches(unknown[0], sorted(names), n=1, cutoff=0.5)
        hint = f"; did you mean {near[0]!r}?" if near else ""
        raise ValueError(f"nominal.body_mass_scale names no body {unknown[0][:80]!r} "
                         f"(bodies: {', '.join(sorted(names))}){hint}")


def scale_masses(spec: mujoco.MjSpec, scale: float = 1.0,
                 per_body: dict[str, float] | None = None) -> mujoco.MjSpec:
    """Scale every body's mass and inertia by ``scale`` (times ``per_body[name]``).

    The inertial properties are taken from the compiled model, so bodies whose
    inertia MuJoCo infers from their geoms scale too: each becomes an explicit
    inertial with the scaled values.  Used for a perturbed nominal model of any
    MJCF.
    """
    per_body = dict(per_body or {})
    model = spec.compile()
    names = {model.body(i).name for i in range(1, model.nbody)}
    check_bodies(per_body, names)
    for i in range(1, model.nbody):
        b = spec.body(model.body(i).name)
        f = scale * per_body.get(model.body(i).name, 1.0)
        b.explicitinertial = True
        b.mass = float(model.body_mass[i]) * f
        b.ipos = model.body_ipos[i].copy()
        b.iquat = model.body_iquat[i].copy()
        b.inertia = model.body_inertia[i] * f
    return spec


def joints(model: mujoco.MjModel) -> list[tuple[str, str]]:
    """``(name, type)`` of each joint of ``model`` in its order (type ``hinge``, ``slide``,
    ``ball`` or ``free``; a joint without a name is ``joint<i>``)."""
    return [(model.joint(j).name or f"joint{j}",
             mujoco.mjtJoint(int(model.jnt_type[j])).name.removeprefix("mjJNT_").lower())
            for j in range(model.njnt)]


def joint_mismatch(robot: Sequence[tuple[str, str]], nominal: Sequence[tuple[str, str]]
                   ) -> str | None:
    """How the nominal model's joints (:func:`joints`) differ from the robot's, or None.

    What "the same robot" means here: as many joints, of the same types, in the
    same order, so that joint i of one is joint i of the other.  The observers
    take the remote's q, qd and torques by index and integrate them through the
    nominal model, so nothing else is required: names may differ (a vendor's
    file names its joints its own way), and so may bodies, masses, lengths,
    axes, limits and actuators (they are what a nominal model gets wrong).
    The answer names the first difference: the counts, or the first joint (by
    index) whose type differs, with both names and types.
    """
    if len(robot) != len(nominal):
        return f"has {len(nominal)} joints, the remote's robot {len(robot)}"
    for i, ((rn, rt), (nn, nt)) in enumerate(zip(robot, nominal, strict=True)):
        if rt != nt:
            return (f"joint {i} {nn[:80]!r} is a {nt} joint, the remote's robot's joint {i} "
                    f"{rn[:80]!r} a {rt} joint")
    return None


def is_two_link(spec: mujoco.MjSpec) -> bool:
    return spec.body("link_a") is not None and spec.body("link_b") is not None


def two_link_spec(name: str, m_a: float, m_b: float, l_a: float, l_b: float) -> mujoco.MjSpec:
    """The two-link arm's spec with its tip masses and link lengths replaced.

    Used for the paper's perturbed nominal model (m_a = 0.5, m_b = 0.3,
    l_a = l_b = 0.4): the point mass of each link sits at its tip (``ipos``),
    link b is mounted at the tip of link a (``pos``), and the drawn rods follow.
    """
    spec = load_spec(name)
    a, b = spec.body("link_a"), spec.body("link_b")
    if a is None or b is None:
        raise ValueError(f"{name}: the two-link nominal model needs bodies 'link_a' and 'link_b'")
    a.mass, a.ipos = m_a, [0.0, 0.0, -l_a]
    b.mass, b.ipos, b.pos = m_b, [0.0, 0.0, -l_b], [0.0, 0.0, -l_a]
    for geom, length in ((spec.geom("rod_a"), l_a), (spec.geom("rod_b"), l_b)):
        if geom is not None:
            geom.fromto = [0.0, 0.0, 0.0, 0.0, 0.0, -length]
    site = spec.site("tip")
    if site is not None:
        site.pos = [0.0, 0.0, -l_b]
    return spec
