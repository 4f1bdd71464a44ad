"""A mesh-free 7-DOF Barrett WAM for PyBullet, generated from its standard DH table.

pybullet_data ships no WAM, so both testbeds build one: capsule links along the DH offsets,
masses from Barrett's WAM datasheet (as used by libbarrett's default configuration), joint
limits from the datasheet. Forward kinematics match the DH table (tests check it against a
plain numpy DH chain). No simulator import here: this module writes URDF text.

Standard DH (docs/sources.md, PyBullet):
frame i = frame i-1 * Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i).
In URDF the rotation about z comes first, so joint i sits at the constant part of row i-1.
"""

from __future__ import annotations

import math

DH_D = (0.0, 0.0, 0.55, 0.0, 0.3, 0.0, 0.0609)
DH_A = (0.0, 0.0, 0.045, -0.045, 0.0, 0.0, 0.0)
DH_ALPHA = (-math.pi / 2, math.pi / 2, -math.pi / 2, math.pi / 2, -math.pi / 2, math.pi / 2, 0.0)
# Link masses (kg) of the 7-DOF WAM (Barrett WAM datasheet / libbarrett wam7 configuration).
LINK_MASS = (10.7677, 3.8749, 1.8023, 2.4007, 0.1237, 0.4176, 0.0691)
# Joint limits (rad) from the WAM datasheet.
LIMITS = ((-2.6, 2.6), (-2.0, 2.0), (-2.8, 2.8), (-0.9, 3.1), (-4.76, 1.24), (-1.6, 1.6),
          (-3.0, 3.0))
EFFORT = (60.0, 60.0, 45.0, 30.0, 10.0, 10.0, 5.0)  # N m, continuous joint torques
#: The joint position servo's gains, libbarrett's defaults for the 7-DOF WAM (N m/rad, N m s/rad):
#: the arm's compliance in both testbeds (params.toml [wam] holds the run's values).
SERVO_KP = (900.0, 2500.0, 600.0, 500.0, 50.0, 50.0, 8.0)
SERVO_KD = (10.0, 20.0, 5.0, 2.0, 0.5, 0.5, 0.05)
JOINT_NAMES = tuple(f"wam_j{i}" for i in range(1, 8))


def _inertial(mass: float, length: float, radius: float, com: tuple[float, float, float]) -> str:
    # solid cylinder about its own axis, conservatively isotropic: a stable, simple tensor
    ixx = mass * (3 * radius**2 + max(length, radius) ** 2) / 12.0
    izz = 0.5 * mass * radius**2
    i = max(ixx, izz, 1e-5)
    return (f'<inertial><origin xyz="{com[0]:.6f} {com[1]:.6f} {com[2]:.6f}"/>'
            f'<mass value="{mass:.6f}"/><inertia ixx="{i:.6g}" iyy="{i:.6g}" izz="{i:.6g}" '
            f'ixy="0" ixz="0" iyz="0"/></inertial>')


def _capsule_between(vec: tuple[float, float, float], radius: float) -> str:
    """Visual+collision capsule from the link origin to ``vec`` (in the link frame)."""
    x, y, z = vec
    length = math.sqrt(x * x + y * y + z * z)
    if length < 1e-6:
        geom = f'<sphere radius="{radius:.4f}"/>'
        origin = '<origin xyz="0 0 0"/>'
    else:
        # rotate the capsule's z axis onto vec
        pitch = math.acos(max(-1.0, min(1.0, z / length)))
        yaw = math.atan2(y, x)
        origin = (f'<origin xyz="{x / 2:.6f} {y / 2:.6f} {z / 2:.6f}" '
                  f'rpy="0 {pitch:.6f} {yaw:.6f}"/>')
        geom = f'<capsule radius="{radius:.4f}" length="{length:.6f}"/>'
    return (f"<visual>{origin}<geometry>{geom}</geometry></visual>"
            f"<collision>{origin}<geometry>{geom}</geometry></collision>")


def _row_offset(i: int) -> tuple[tuple[float, float, float], float]:
    """Translation (in link i's frame) and roll of the constant part of DH row i (0-based)."""
    return (DH_A[i], 0.0, DH_D[i]), DH_ALPHA[i]


def wam_urdf(tool_links: str = "", name: str = "wam", base_xyz=(0.0, 0.0, 0.0)) -> str:
    """URDF of the WAM; ``tool_links`` is URDF text whose root link is joined to the flange.

    The tool snippet must contain a link named ``tool_root`` (it is fixed to the last DH frame).
    """
    parts = [f'<?xml version="1.0"?>\n<robot name="{name}">',
             '<link name="world_base"><inertial><mass value="0"/>'
             '<inertia ixx="0" iyy="0" izz="0" ixy="0" ixz="0" iyz="0"/></inertial></link>']
    radii = (0.06, 0.05, 0.045, 0.04, 0.035, 0.03, 0.03)
    parent = "world_base"
    origin = (f'<origin xyz="{base_xyz[0]} {base_xyz[1]} {base_xyz[2]}" rpy="0 0 0"/>')
    for i in range(7):
        link = f"wam_link{i + 1}"
        vec, _ = _row_offset(i)
        com = (vec[0] / 2, vec[1] / 2, vec[2] / 2)
        length = math.sqrt(sum(v * v for v in vec))
        parts.append(f'<link name="{link}">{_inertial(LINK_MASS[i], length, radii[i], com)}'
                     f'{_capsule_between(vec, radii[i])}</link>')
        lo, hi = LIMITS[i]
        parts.append(
            f'<joint name="{JOINT_NAMES[i]}" type="revolute"><parent link="{parent}"/>'
            f'<child link="{link}"/>{origin}<axis xyz="0 0 1"/>'
            f'<limit lower="{lo}" upper="{hi}" effort="{EFFORT[i]}" velocity="3.0"/>'
            f'<dynamics damping="0.0" friction="0.0"/></joint>')
        vec, roll = _row_offset(i)
        origin = f'<origin xyz="{vec[0]} {vec[1]} {vec[2]}" rpy="{roll:.10f} 0 0"/>'
        parent = link
    if tool_links:
        parts.append(f'<joint name="wam_flange" type="fixed"><parent link="{parent}"/>'
                     f'<child link="tool_root"/>{origin}</joint>')
        parts.append(tool_links)
    parts.append("</robot>\n")
    return "\n".join(parts)


def dh_forward(q: list[float] | tuple[float, ...]) -> list[list[float]]:
    """4x4 pose of the last DH frame for joint angles ``q`` (plain lists: the reference FK)."""

    def mul(a, b):
        return [[sum(a[r][k] * b[k][c] for k in range(4)) for c in range(4)] for r in range(4)]

    t = [[1.0 if r == c else 0.0 for c in range(4)] for r in range(4)]
    for i in range(7):
        ct, st = math.cos(q[i]), math.sin(q[i])
        ca, sa = math.cos(DH_ALPHA[i]), math.sin(DH_ALPHA[i])
        row = [[ct, -st * ca, st * sa, DH_A[i] * ct],
               [st, ct * ca, -ct * sa, DH_A[i] * st],
               [0.0, sa, ca, DH_D[i]],
               [0.0, 0.0, 0.0, 1.0]]
        t = mul(t, row)
    return t


def kinematics(q, tool=(0.0, 0.0, 0.0)):
    """Pose and 6 x 7 geometric Jacobian of a point ``tool`` (metres, in the last DH frame).

    numpy, for control loops (the DLO testbed calls it twice a control step): returns
    (position (3,), rotation (3, 3), jacobian (6, 7)); the Jacobian's rows are [linear;
    angular] in the base frame. The cross products are written out as np.cross computes them
    (each component a product minus a product), the DH rows' constant terms computed once, and
    the Jacobian is in Fortran order as the np.vstack of transposes it replaces left it: a
    product with it calls BLAS with the same layout, hence the same kernel and the same bits
    (in C order the DLO runs' last bits moved, and a cleat run's force error by 2 %)."""
    import numpy as np

    t = np.eye(4)
    origins, axes = np.empty((8, 3)), np.empty((8, 3))
    origins[0], axes[0] = t[:3, 3], t[:3, 2]
    for i, (ca, sa, a, d) in enumerate(_DH_CONST):
        ct, st = math.cos(q[i]), math.sin(q[i])
        row = np.array([[ct, -st * ca, st * sa, a * ct],
                        [st, ct * ca, -ct * sa, a * st],
                        [0.0, sa, ca, d],
                        [0.0, 0.0, 0.0, 1.0]])
        t = t @ row
        origins[i + 1], axes[i + 1] = t[:3, 3], t[:3, 2]
    rot = t[:3, :3]
    p = t[:3, 3] + rot @ np.asarray(tool, dtype=float)
    z = axes[:7]
    r = p - origins[:7]
    jac = np.empty((6, 7), order="F")
    jac[0] = z[:, 1] * r[:, 2] - z[:, 2] * r[:, 1]
    jac[1] = z[:, 2] * r[:, 0] - z[:, 0] * r[:, 2]
    jac[2] = z[:, 0] * r[:, 1] - z[:, 1] * r[:, 0]
    jac[3:] = z.T
    return p, rot, jac


#: each DH row's constant terms: cos and sin of alpha, a, d
_DH_CONST = tuple((math.cos(DH_ALPHA[i]), math.sin(DH_ALPHA[i]), DH_A[i], DH_D[i])
                  for i in range(7))
