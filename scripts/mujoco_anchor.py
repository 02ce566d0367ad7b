#!/usr/bin/env python3
"""MuJoCo anchor for the physics benchmarks: the docking scene of `resdock-physics`
rebuilt in MuJoCo, checked to behave like ours, and timed the way `substep_cost` times ours.

Not part of the build or the tests (MuJoCo is not a dependency of resdock). To run it:

    python3 -m venv /tmp/mjvenv && /tmp/mjvenv/bin/pip install -r scripts/requirements-mujoco.txt
    cargo build --release -p resdock-physics --example substep_cost
    /tmp/mjvenv/bin/python scripts/mujoco_anchor.py [--rounds 3] [--ours PATH] [--checks-only]

`--ours` is the `substep_cost` binary (default `target/release/examples/substep_cost`). The
script prints the fidelity checks, then alternates `substep_cost default` and the MuJoCo timing
`--rounds` times, back to back, and prints the table. Exit status 1 when a fidelity check of the
chosen configuration fails, 2 on bad input (a missing binary, a bad URDF, an IK failure).

The scene (defaults of `SceneConfig`, `crates/physics/src/{config,geometry,scene}.rs`):
- The arm is read from `assets/kr210/kr210_r2700_2.urdf` and written as MJCF here (not with
  MuJoCo's URDF compiler, which would also load the URDF's collision boxes): six hinges with the
  URDF origins, axes, limits and inertials, no colliders on the links. The links feel no gravity
  (`gravcomp="1"`, our `RobotGravity::Compensated`); the segment, a child body of link_6 without a
  joint (welded, as ours is welded into link_6), feels its weight at its centre of mass.
- Segment: 150 kg thin-walled barrel (R 0.5 m, L 0.6 m, I_zz = mR^2, I_xx = m(R^2/2 + L^2/12)) at
  S = tool0 * T(0, 0, 0.7 m); two rounded pins (radius 20 mm, edge radius 0.75 mm, length 60 mm)
  at x_S = +-0.4 m and two 60 x 60 x 10 mm landing pads at y_S = +-0.35 m.
- Base at B = T(1.6, 0, 0.6) * Ry(pi): two bores of 16 convex wedges each with the vertices of
  ours (facets at pin radius + 1 mm clearance, 45-degree 1 mm chamfer, 70 mm deep, 25 mm wall);
  two 120 x 120 x 20 mm pads. Only segment <-> base pairs collide. Friction 0.15, condim 3.
- Drives: ours are `q''_cmd = k (q_ref - q) + d (q'_ref - q')`, k = 1e5 1/s^2, d = 2 sqrt(k),
  scaled by the joint's apparent inertia m_i = 1 / (M^-1)_ii, bounded by the URDF effort, solved
  by rapier as a soft velocity constraint, i.e. backward Euler toward q_ref + h q'_ref. Here: a
  position actuator per joint with kp = m_i k, kv = m_i d, forcerange = +-effort, ctrl = q_ref +
  (h + d/k) q'_ref (the feed-forward), under MuJoCo's `discrete` integrator, which treats kp and
  kv implicitly (backward Euler in M + hD + h^2 K). m_i is refreshed at each reset and each
  control period (rapier: every solver substep). The setpoint interpolator is ours, ported below.
- Steps: rapier splits each 1/120 s step into 4 solver substeps (`solver_iterations` = 4, dt/4
  each, one collision pass per 1/120 s). Here 4 `mj_step`s of 1/480 s per 1/120 s step
  (`--substeps 4`), each with its own collision pass. With 1 step of 1/120 s the drives chatter
  at the effort bound (the torques flip between +-effort every few steps) and the contact checks
  fail; that variant is timed too, for reference.
- Contacts: MuJoCo's soft contacts with solref (0.005 s, 1) (its floor is 2 steps = 0.0042 s),
  default solimp, pyramidal cone, Newton solver at its default tolerance, MuJoCo 4's speculative
  contacts on. Rapier's are rigid up to its solver, with speculative contacts within 0.3 mm plus a
  look-ahead, and recycles a pair's contact points while it moves less than 0.02 mm; MuJoCo
  recomputes every pair every step. Pins are a convex mesh (64 facets whose mid-lines lie at the
  radius, vertices 0.024 mm outside, 4 segments per rounded edge), not parry's exact
  round cylinder.
"""
import argparse
import math
import os
import re
import subprocess
import sys
import time
import xml.etree.ElementTree as ET

import mujoco
import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
URDF = os.path.join(REPO, "assets", "kr210", "kr210_r2700_2.urdf")
DT = 1.0 / 120.0

# SceneConfig defaults (crates/physics/src/config.rs) and geometry constants (geometry.rs).
CLEARANCE = 1.0e-3
DEPTH = 0.060
CHAMFER = 1.0e-3
PIN_R = 0.020
PIN_EDGE = 0.75e-3
PIN_OFFSET = 0.40
WEDGES = 16
SEG_MASS = 150.0
SEG_R = 0.5
SEG_L = 0.6
GRASP = 0.1
BASE_POS = (1.6, 0.0, 0.6)
K = 1.0e5
D = 2.0 * math.sqrt(K)
MAX_ACC = (2.0, 2.0, 3.0, 6.0, 6.0, 6.0)
GRAVITY = 9.81
FRICTION = 0.15
SEG_PAD = (0.03, 0.03, 0.005)
BASE_PAD = (0.06, 0.06, 0.01)
PAD_OFFSET = 0.35
BORE_WALL = 0.025
BORE_RELIEF = 0.010
TOUCH = 1.0e-4  # resdock_physics::TOUCH_DISTANCE
SEED = (0.0, -1.2, 1.0, 0.0, 1.7, 0.0)  # the IK seed of substep_cost and the tests


class AnchorError(Exception):
    """Bad input: a missing file, a malformed URDF, an IK that does not converge."""


def rpy_quat(rpy):
    """URDF rpy (fixed axes: R = Rz(yaw) Ry(pitch) Rx(roll)) -> MuJoCo quaternion (w, x, y, z)."""
    r, p, y = rpy
    cr, sr = math.cos(r / 2), math.sin(r / 2)
    cp, sp = math.cos(p / 2), math.sin(p / 2)
    cy, sy = math.cos(y / 2), math.sin(y / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def qmul(a, b):
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, np.asarray(a, float), np.asarray(b, float))
    return out


def qrot(q, v):
    out = np.zeros(3)
    mujoco.mju_rotVecQuat(out, np.asarray(v, float), np.asarray(q, float))
    return out


def compose(p1, q1, p2, q2):
    """(p1, q1) * (p2, q2) for poses given as position + quaternion."""
    return np.asarray(p1, float) + qrot(q1, p2), qmul(q1, q2)


def parse_urdf(path):
    """The KR210 chain base_link -> link_6 -> tool0: per hinge its origin, axis, limits, and the
    child link's inertial; the fixed link6-tool0 origin."""
    if not os.path.exists(path):
        raise AnchorError(f"URDF not found: {path}")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise AnchorError(f"{path}: {e}") from e

    def floats(el, attr, n):
        v = [float(x) for x in el.get(attr, " ".join(["0"] * n)).split()]
        if len(v) != n or not all(math.isfinite(x) for x in v):
            raise AnchorError(
                f"{path}: <{el.tag}> {attr}={el.get(attr)!r} is not {n} finite numbers")
        return v

    links = {}
    for link in root.findall("link"):
        inert = link.find("inertial")
        if inert is None:
            continue
        o = inert.find("origin")
        i = inert.find("inertia")
        m = float(inert.find("mass").get("value"))
        off = [float(i.get(a)) for a in ("ixy", "ixz", "iyz")]
        if any(abs(x) > 0 for x in off):
            raise AnchorError(f"{path}: link {link.get('name')}: off-diagonal inertia unsupported")
        links[link.get("name")] = (m, floats(o, "xyz", 3), rpy_quat(floats(o, "rpy", 3)),
                                   [float(i.get(a)) for a in ("ixx", "iyy", "izz")])
    joints = {j.get("name"): j for j in root.findall("joint")}
    chain = []
    parent = "base_link"
    for n in range(1, 7):
        j = joints.get(f"joint_{n}")
        if j is None or j.get("type") != "revolute" or j.find("parent").get("link") != parent:
            raise AnchorError(f"{path}: joint_{n} is not a revolute joint after {parent}")
        child = j.find("child").get("link")
        o, lim = j.find("origin"), j.find("limit")
        chain.append(dict(name=j.get("name"), child=child, pos=floats(o, "xyz", 3),
                          quat=rpy_quat(floats(o, "rpy", 3)), axis=floats(j.find("axis"), "xyz", 3),
                          lower=float(lim.get("lower")), upper=float(lim.get("upper")),
                          effort=float(lim.get("effort")), velocity=float(lim.get("velocity")),
                          inertial=links[child]))
        parent = child
    t = joints.get("link6-tool0")
    if t is None:
        raise AnchorError(f"{path}: no fixed joint link6-tool0")
    o = t.find("origin")
    return chain, (floats(o, "xyz", 3), rpy_quat(floats(o, "rpy", 3)))


def fmt(v):
    return " ".join(f"{x:.17g}" for x in v)


def pin_vertices(facets, arc):
    """A rounded cylinder along z (parry's round_cylinder: a cylinder of radius r - b and half
    length h - b, Minkowski-summed with a sphere of radius b) as a convex point set: `facets`
    around, whose facet mid-lines lie at the nominal radius, and `arc` segments per rounded edge."""
    h, b = DEPTH / 2, PIN_EDGE
    k = 1.0 / math.cos(math.pi / facets)
    pts = []
    for i in range(facets):
        th = 2 * math.pi * i / facets
        for s in (-1.0, 1.0):
            for a in range(arc + 1):
                phi = 0.5 * math.pi * a / arc
                r = ((PIN_R - b) + b * math.cos(phi)) * k
                pts.append((r * math.cos(th), r * math.sin(th), s * ((h - b) + b * math.sin(phi))))
    return [c for p in pts for c in p]


def wedge_vertices(i):
    """Wedge i of a bore, exactly as `geometry::bore_shape`: facets at the bore radius, a 45-degree
    chamfer at the mouth (z = 0), depth = insertion depth + relief, along +z (into the base)."""
    half = math.pi / WEDGES
    k = 1.0 / math.cos(half)
    rb = PIN_R + CLEARANCE
    depth = DEPTH + BORE_RELIEF
    prof = [(rb * k, depth), (rb * k, CHAMFER), ((rb + CHAMFER) * k, 0.0),
            ((rb + CHAMFER + BORE_WALL) * k, 0.0), ((rb + CHAMFER + BORE_WALL) * k, depth)]
    pts = []
    for th in (2 * half * i, 2 * half * (i + 1)):
        for r, z in prof:
            pts += [r * math.cos(th), r * math.sin(th), z]
    return pts


def build_mjcf(chain, tool0, opts):
    """The scene as an MJCF string."""
    flags = []
    if opts.speculative:
        flags.append('speculative="enable"')
    xml = ['<mujoco model="resdock_docking">',
           '<compiler angle="radian" inertiafromgeom="false" autolimits="true"/>',
           f'<option timestep="{DT / opts.substeps!r}" gravity="0 0 {-GRAVITY}" '
           f'integrator="{opts.integrator}" cone="{opts.cone}">',
           f'<flag {" ".join(flags)}/>' if flags else "<flag/>",
           "</option>",
           f'<default><geom friction="{FRICTION} 0 0" solref="{opts.solref}" '
           f'solimp="{opts.solimp}" condim="3"/></default>',
           "<asset>",
           f'<mesh name="pin" vertex="{fmt(pin_vertices(opts.pin_facets, 4))}"/>']
    for i in range(WEDGES):
        xml.append(f'<mesh name="wedge{i}" vertex="{fmt(wedge_vertices(i))}"/>')
    xml += ["</asset>", "<worldbody>"]
    seg = 'contype="1" conaffinity="2"'
    base = 'contype="2" conaffinity="1"'
    close = []
    for j in chain:
        m, ipos, iquat, diag = j["inertial"]
        xml.append(f'<body name="{j["child"]}" pos="{fmt(j["pos"])}" quat="{fmt(j["quat"])}" '
                   f'gravcomp="1">')
        xml.append(f'<inertial mass="{m!r}" pos="{fmt(ipos)}" quat="{fmt(iquat)}" '
                   f'diaginertia="{fmt(diag)}"/>')
        xml.append(f'<joint name="{j["name"]}" type="hinge" axis="{fmt(j["axis"])}" '
                   f'range="{j["lower"]!r} {j["upper"]!r}"/>')
        close.append("</body>")
    # link_6: tool0 site, then the segment welded at S = tool0 * T(0, 0, grasp + length).
    tpos, tquat = tool0
    spos, squat = compose(tpos, tquat, (0, 0, GRASP + SEG_L), (1, 0, 0, 0))
    ixx = SEG_MASS * (SEG_R ** 2 / 2 + SEG_L ** 2 / 12)
    xml.append(f'<site name="tool0" pos="{fmt(tpos)}" quat="{fmt(tquat)}"/>')
    xml.append(f'<body name="segment" pos="{fmt(spos)}" quat="{fmt(squat)}">')
    xml.append(f'<inertial mass="{SEG_MASS}" pos="0 0 {-SEG_L / 2}" '
               f'diaginertia="{ixx!r} {ixx!r} {SEG_MASS * SEG_R ** 2!r}"/>')
    xml.append('<site name="S"/>')
    for sx in (-1, 1):
        xml.append(f'<geom name="pin{sx:+d}" type="mesh" mesh="pin" '
                   f'pos="{sx * PIN_OFFSET} 0 {DEPTH / 2}" {seg}/>')
    for sy in (-1, 1):
        xml.append(f'<geom name="spad{sy:+d}" type="box" size="{fmt(SEG_PAD)}" '
                   f'pos="0 {sy * PAD_OFFSET} {-SEG_PAD[2]}" {seg}/>')
    xml.append("</body>")
    xml += close
    # Base frame B = T(base_position) * Ry(pi).
    xml.append(f'<body name="base" pos="{fmt(BASE_POS)}" quat="0 0 1 0">')
    xml.append('<site name="B"/>')
    for sx in (-1, 1):
        for i in range(WEDGES):
            xml.append(f'<geom name="bore{sx:+d}_{i}" type="mesh" mesh="wedge{i}" '
                       f'pos="{sx * PIN_OFFSET} 0 0" {base}/>')
    for sy in (-1, 1):
        xml.append(f'<geom name="bpad{sy:+d}" type="box" size="{fmt(BASE_PAD)}" '
                   f'pos="0 {sy * PAD_OFFSET} {BASE_PAD[2]}" {base}/>')
    xml += ["</body>", "</worldbody>", "<actuator>"]
    for j in chain:
        xml.append(f'<position name="{j["name"]}" joint="{j["name"]}" kp="1" kv="0" '
                   f'forcerange="{-j["effort"]!r} {j["effort"]!r}"/>')
    xml += ["</actuator>", "</mujoco>"]
    return "\n".join(xml)


class Scene:
    """The MuJoCo scene with our drive law and setpoint interpolator."""

    def __init__(self, opts):
        chain, tool0 = parse_urdf(URDF)
        self.chain = chain
        self.opts = opts
        self.model = mujoco.MjModel.from_xml_string(build_mjcf(chain, tool0, opts))
        self.data = mujoco.MjData(self.model)
        self.scratch = mujoco.MjData(self.model)
        self.tool = self.model.site("tool0").id
        self.s_site = self.model.site("S").id
        self.b_site = self.model.site("B").id
        self.seg_body = self.model.body("segment").id
        self.vmax = np.array([j["velocity"] for j in chain])
        self.target = np.zeros(6)
        self.qr = np.zeros(6)
        self.vr = np.zeros(6)
        # implicitfast treats kv implicitly but kp explicitly: the extra h*k of damping makes the
        # position term implicit too, so one step is our backward-Euler PD exactly (see gains()).
        self.h = DT / opts.substeps
        self.extra_damping = K * self.h if opts.integrator == "implicitfast" else 0.0

    def gains(self):
        """Sets kp_i = m_i k, kv_i = m_i (d + extra), m_i = 1 / (M^-1)_ii at the current q."""
        m, d = self.model, self.data
        mujoco.mj_forward(m, d)
        minv = np.zeros((6, 6))
        mujoco.mj_solveM(m, d, minv, np.eye(6))
        meff = 1.0 / np.diag(minv)
        m.actuator_gainprm[:, 0] = meff * K
        m.actuator_biasprm[:, 1] = -meff * K
        m.actuator_biasprm[:, 2] = -meff * (D + self.extra_damping)
        return meff

    def reset(self, q):
        self.data = mujoco.MjData(self.model)
        self.data.qpos[:] = q
        self.target[:] = q
        self.qr[:] = q
        self.vr[:] = 0.0
        self.gains()
        self.write_ctrl()
        mujoco.mj_forward(self.model, self.data)

    def write_ctrl(self):
        # tau = kp (ctrl - q) - kv qd with ctrl = q_ref + (h + d / k) qd_ref: the velocity
        # feed-forward, and the reference's advance over the step that rapier's soft motor
        # constraint also carries (its rhs is backward Euler toward q_ref + h qd_ref).
        self.data.ctrl[:] = self.qr + (self.h + D / K) * self.vr

    def advance_reference(self):
        """`DockingScene::advance_reference`: per joint the time-optimal approach
        v_des = sign(e) min(v_max, sqrt(2 a |e|)), reached under the acceleration bound."""
        for i in range(6):
            a = MAX_ACC[i]
            e = self.target[i] - self.qr[i]
            v_des = math.copysign(min(self.vmax[i], math.sqrt(2 * a * abs(e))), e)
            self.vr[i] += min(max(v_des - self.vr[i], -a * DT), a * DT)
            dq = self.vr[i] * DT
            if e == 0.0 or (dq * e > 0.0 and abs(dq) >= abs(e)):
                self.qr[i] = self.target[i]
                self.vr[i] = 0.0
            else:
                self.qr[i] += dq

    def step(self):
        self.advance_reference()
        self.write_ctrl()
        mujoco.mj_step(self.model, self.data, nstep=self.opts.substeps)
        if not np.all(np.isfinite(self.data.qpos)):
            raise AnchorError(f"non-finite state at t = {self.data.time:.3f} s")

    def pose(self, site, data=None):
        d = self.data if data is None else data
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, d.site_xmat[site])
        return d.site_xpos[site].copy(), q

    def ik(self, seed, tpos, tquat, tol=1e-10, iters=200, lam=1e-3):
        """Damped least squares on the tool0 site, from `seed` (our kinematics layer's method)."""
        m, d = self.model, self.scratch
        q = np.array(seed, float)
        jp, jr = np.zeros((3, 6)), np.zeros((3, 6))
        for _ in range(iters):
            d.qpos[:] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            p, cq = self.pose(self.tool, d)
            neg, dq, rot = np.zeros(4), np.zeros(4), np.zeros(3)
            mujoco.mju_negQuat(neg, cq)
            mujoco.mju_mulQuat(dq, np.asarray(tquat, float), neg)
            mujoco.mju_quat2Vel(rot, dq, 1.0)
            e = np.concatenate([np.asarray(tpos) - p, rot])
            if np.linalg.norm(e[:3]) < tol and np.linalg.norm(e[3:]) < tol:
                return q
            mujoco.mj_jacSite(m, d, jp, jr, self.tool)
            j = np.vstack([jp, jr])
            q = q + j.T @ np.linalg.solve(j @ j.T + lam ** 2 * np.eye(6), e)
        raise AnchorError(f"IK did not converge to {tpos} (residual {np.linalg.norm(e):.3g})")

    def goal(self):
        """Tool0 pose with S = B, and the base rotation."""
        bp, bq = self.pose(self.b_site)
        gp, gq = compose(bp, bq, (0, 0, -(GRASP + SEG_L)), (1, 0, 0, 0))
        return gp, gq, bq

    def approach(self, height, lateral):
        """`testutil::approach_pose`: tool0 `height` back along the insertion axis from the goal,
        shifted by `lateral` (x_B, y_B)."""
        gp, gq, bq = self.goal()
        return gp + qrot(bq, (lateral[0], lateral[1], -height)), gq

    def contacts(self):
        """Net contact force on the segment (world, N), deepest penetration (m), touching points."""
        m, d = self.model, self.data
        f = np.zeros(3)
        pen, count = 0.0, 0
        f6 = np.zeros(6)
        for i in range(d.ncon):
            c = d.contact[i]
            pen = max(pen, -c.dist)
            count += c.dist < TOUCH
            mujoco.mj_contactForce(m, d, i, f6)
            fw = c.frame.reshape(3, 3).T @ f6[:3]  # on geom2, along the normal geom1 -> geom2
            f += fw if m.geom_bodyid[c.geom2] == self.seg_body else -fw
        return f, pen, count

    def nearest(self, a, b):
        """Smallest distance (m, up to 50 mm) between geoms named a* and geoms named b*."""
        m, d = self.model, self.data
        names = [m.geom(i).name for i in range(m.ngeom)]
        ft = np.zeros(6)
        return min(mujoco.mj_geomDistance(m, d, i, j, 0.05, ft)
                   for i, x in enumerate(names) if x.startswith(a)
                   for j, y in enumerate(names) if y.startswith(b))

    def segment_in_base(self):
        sp, sq = self.pose(self.s_site)
        bp, bq = self.pose(self.b_site)
        nb = np.zeros(4)
        mujoco.mju_negQuat(nb, bq)
        return qrot(nb, sp - bp)


def insert(sc, lateral, start, end_depth, speed, hold):
    """`testutil::insert`: reset `start` above the seat, move the targets along the insertion axis
    at `speed` to `end_depth` past the seat (a new IK target every 12 substeps), hold `hold` s."""
    sc.reset(SEED)
    q = sc.ik(SEED, *sc.approach(start, lateral))
    sc.reset(q)
    travel = start + end_depth
    steps = math.ceil(travel / speed / DT)
    hold_steps = math.ceil(hold / DT)
    max_pen = max_force = 0.0
    for k in range(steps + hold_steps):
        if k < steps and k % 12 == 0:
            h = start - travel * (min(k + 12, steps) / steps)
            q = sc.ik(q, *sc.approach(h, lateral))
            sc.target[:] = q
            sc.gains()
        sc.step()
        f, pen, _ = sc.contacts()
        max_pen = max(max_pen, pen)
        max_force = max(max_force, float(np.linalg.norm(f)))
    f, pen, count = sc.contacts()
    return dict(gap=-sc.segment_in_base()[2], s_in_b=sc.segment_in_base(), force=f,
                max_pen=max_pen, max_force=max_force, count=count, bq=sc.goal()[2])


def checks(opts):
    """The fidelity tests of `scene_tests.rs`, on the MuJoCo scene. Returns the failures."""
    sc = Scene(opts)
    fails = []

    def report(name, ok, text):
        print(f"  [{'ok' if ok else 'FAIL'}] {name}: {text}")
        if not ok:
            fails.append(name)

    print(f"fidelity checks ({opts.integrator}, {opts.substeps} x 1/{120 * opts.substeps} s, "
          f"solref {opts.solref}, solimp {opts.solimp}, "
          f"speculative {'on' if opts.speculative else 'off'}, pin facets {opts.pin_facets}):")
    sc.reset((0.0, -math.pi / 2, math.pi / 2, 0.0, 0.0, 0.0))
    p, _ = sc.pose(sc.tool)
    report("home FK", np.linalg.norm(p - (1.765, 0, 1.910)) < 1e-6,
           f"tool0 at ({p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f}) m, ours (1.765, 0, 1.910)")
    gp, _, _ = sc.goal()
    report("goal", np.linalg.norm(gp - (1.6, 0, 1.3)) < 1e-9,
           f"tool0 at ({gp[0]:.4f}, {gp[1]:.4f}, {gp[2]:.4f}) m seated, ours (1.6, 0, 1.3)")

    # Hold 200 mm above the seat for 2 s: static sag under the 150 kg segment.
    sc.reset(SEED)
    q = sc.ik(SEED, *sc.approach(0.2, (0, 0)))
    sc.reset(q)
    p0, _ = sc.pose(sc.s_site)
    worst, contact = 0.0, 0
    for _ in range(240):
        sc.step()
        worst = max(worst, float(np.linalg.norm(sc.pose(sc.s_site)[0] - p0)))
        contact += sc.contacts()[2]
    sag = p0[2] - sc.pose(sc.s_site)[0][2]
    report("hold", 0.0 < worst < 0.5e-3 and contact == 0,
           f"drift {worst * 1e3:.3f} mm over 2 s, final sag {sag * 1e3:.3f} mm "
           f"(ours: < 0.5 mm, ~0.2 mm static), {contact} contacts")

    # Joint step: 0.05 rad on joints 1, 2, 3, 5 settles within 2 % in <= 0.5 s, overshoot < 10 %.
    q0 = sc.ik(SEED, *sc.approach(0.25, (0, 0)))
    texts, ok = [], True
    for jn in (0, 1, 2, 4):
        sc.reset(q0)
        start = sc.data.qpos[jn]
        sc.target[jn] += 0.05
        over, settled = 0.0, None
        for k in range(1, 121):
            sc.step()
            frac = (sc.data.qpos[jn] - start) / 0.05
            over = max(over, frac - 1)
            settled = (settled or k) if abs(frac - 1) <= 0.02 else None
        ok &= settled is not None and settled * DT <= 0.5 and over < 0.10
        t_settle = settled * DT if settled else float("nan")
        texts.append(f"j{jn + 1} {t_settle:.3f} s/{over * 100:.1f} %")
    report("joint step", ok, "settle/overshoot " + ", ".join(texts) + " (ours: <= 0.5 s, < 10 %)")

    up_of = lambda r: qrot(r["bq"], (0, 0, -1))
    y_of = lambda r: qrot(r["bq"], (0, 1, 0))
    r = insert(sc, (0, 0), 0.1, 0.001, 0.05, 0.3)
    err = float(np.linalg.norm(r["s_in_b"]))
    up = float(r["force"] @ up_of(r))
    report("aligned insertion", err < 1e-3 and r["max_pen"] < 0.5e-3 and up > 100,
           f"seat error {err * 1e3:.3f} mm, max penetration {r['max_pen'] * 1e3:.3f} mm, "
           f"seat reaction {up:.0f} N up (ours: < 1 mm, < 0.5 mm, > 100 N)")
    for e in (1.5e-3, 2.0e-3, 2.5e-3):
        r = insert(sc, (0, e), 0.07, 0.001, 0.05, 0.3)
        wall = float(r["force"] @ y_of(r))
        report(f"chamfer, {e * 1e3:.1f} mm off", abs(r["gap"]) < 1e-3 and wall < -100
               and r["max_pen"] < 0.5e-3,
               f"gap {r['gap'] * 1e3:.3f} mm, wall force {wall:.0f} N along y_B, max penetration "
               f"{r['max_pen'] * 1e3:.3f} mm (ours: seats, < -100 N, < 0.5 mm)")
    r = insert(sc, (0, 3 * CLEARANCE), 0.1, 0.001, 0.05, 0.3)
    report("blocked, 3.0 mm off", r["gap"] > 0.5 * DEPTH and np.linalg.norm(r["force"]) > 100
           and r["max_pen"] < 1e-3,
           f"gap {r['gap'] * 1e3:.1f} mm, contact force {np.linalg.norm(r['force']):.0f} N, max "
           f"penetration {r['max_pen'] * 1e3:.3f} mm (ours: gap > 30 mm, > 100 N, < 1 mm)")
    return fails


def case_scene(opts, height, y):
    """`substep_cost`'s `scene_at`: IK to the goal shifted by (0, y, -height) in B, reset there,
    60 substeps to settle."""
    sc = Scene(opts)
    sc.reset(SEED)
    q = sc.ik(SEED, *sc.approach(height, (0, y)), tol=1e-9)
    sc.reset(q)
    for _ in range(60):
        sc.step()
    return sc


CASES = (("free", 0.2, 0.0), ("pins in bores", 0.03, 0.0), ("pin on wall", 0.03, 2.0e-3))


def mujoco_costs(opts):
    """Minimum over 15 blocks of 120 steps of this thread's CPU time, µs per step; and per case
    the contact count, the net contact force and the solver's mean iterations per step."""
    out = []
    for name, h, y in CASES:
        sc = case_scene(opts, h, y)
        m, d = sc.model, sc.data
        best = math.inf
        iters = 0
        for _ in range(15):
            t0 = time.thread_time_ns()
            mujoco.mj_step(m, d, nstep=120 * opts.substeps)
            best = min(best, (time.thread_time_ns() - t0) / 120 / 1e3)
            iters += int(d.solver_niter[0])
        f, pen, count = sc.contacts()
        out.append(dict(case=name, us=best, ncon=d.ncon, touching=count,
                        force=float(np.linalg.norm(f)), pen=pen, niter=iters / 15,
                        z=sc.segment_in_base()[2], wall=sc.nearest("pin", "bore"),
                        pads=sc.nearest("spad", "bpad")))
    return out


def ours_costs(binary):
    """One `substep_cost default` run: (free, in bores, on wall) µs per substep."""
    res = subprocess.run([binary, "default"], capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise AnchorError(f"{binary} failed: {res.stderr.strip()}")
    for line in res.stdout.splitlines():
        m = re.match(r"^default\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)\s*$", line)
        if m:
            return [float(x) for x in m.groups()]
    raise AnchorError(f"{binary}: no 'default' row in its output:\n{res.stdout}")


def machine():
    model = "unknown CPU"
    try:
        for line in subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines():
            if line.startswith("Model name:"):
                model = line.split(":", 1)[1].strip()
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} CPUs"


def load():
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3, help="alternating rounds of ours / MuJoCo")
    ap.add_argument("--ours", default=os.path.join(REPO, "target", "release", "examples",
                                                   "substep_cost"))
    ap.add_argument("--checks-only", action="store_true", help="fidelity checks, no timing")
    ap.add_argument("--integrator", default="discrete",
                    choices=["implicitfast", "implicit", "discrete", "Euler"])
    ap.add_argument("--solref", default="0.005 1")
    ap.add_argument("--solimp", default="0.9 0.95 0.001 0.5 2")
    ap.add_argument("--cone", default="pyramidal", choices=["pyramidal", "elliptic"])
    ap.add_argument("--no-speculative", dest="speculative", action="store_false")
    ap.add_argument("--pin-facets", type=int, default=64)
    ap.add_argument("--substeps", type=int, default=4,
                    help="MuJoCo steps per 1/120 s substep (rapier takes 4 solver substeps)")
    opts = ap.parse_args()
    if opts.rounds < 1 or opts.pin_facets < 8 or opts.substeps < 1:
        print("--rounds and --substeps must be >= 1, --pin-facets >= 8", file=sys.stderr)
        return 2
    try:
        if not opts.checks_only and not os.access(opts.ours, os.X_OK):
            raise AnchorError(f"{opts.ours} is not an executable: build it with `cargo build "
                              "--release -p resdock-physics --example substep_cost` or pass --ours")
        print(f"mujoco {mujoco.__version__}, numpy {np.__version__}, {machine()}")
        fails = checks(opts)
        if opts.checks_only:
            return 1 if fails else 0
        # The same scene in one MuJoCo step per substep (the contact time constant raised to
        # MuJoCo's floor of 2 steps): cheaper, but its drives chatter at the effort bound.
        single = argparse.Namespace(**{**vars(opts), "substeps": 1, "solref": "0.0167 1"})
        print("\none-step variant (timed only):")
        checks(single)
        print(f"\ntiming: min over 15 blocks of 120 steps of thread CPU time, µs per 1/120 s "
              f"step; {opts.rounds} rounds, ours then MuJoCo, back to back")
        ours, theirs, singles = [], [], []
        for r in range(opts.rounds):
            a = ours_costs(opts.ours)
            la = load()
            b = mujoco_costs(opts)
            c1 = mujoco_costs(single)
            lb = load()
            ours.append(a)
            theirs.append([c["us"] for c in b])
            singles.append([c["us"] for c in c1])
            print(f"  round {r + 1}: ours {a[0]:.1f} / {a[1]:.1f} / {a[2]:.1f} (load {la}); "
                  f"MuJoCo {b[0]['us']:.1f} / {b[1]['us']:.1f} / {b[2]['us']:.1f}, "
                  f"1 step: {c1[0]['us']:.1f} / {c1[1]['us']:.1f} / {c1[2]['us']:.1f} (load {lb})")
        print("  MuJoCo state per case (last round): " + "; ".join(
            f"{c['case']}: S at z_B = {c['z'] * 1e3:+.1f} mm, pin-wall {c['wall'] * 1e3:.3f} mm, "
            f"pad-pad {c['pads'] * 1e3:.3f} mm, {c['ncon']} contacts ({c['touching']} touching), "
            f"|F| {c['force']:.0f} N, {c['niter']:.1f} solver iterations"
            for c in b))
        ours, theirs, singles = np.array(ours), np.array(theirs), np.array(singles)
        rng = lambda a, i: f"{a[:, i].min():.1f} ({a[:, i].min():.1f}–{a[:, i].max():.1f})"

        def ratio(a, b, i):
            per = a[:, i] / b[:, i]
            return f"{a[:, i].min() / b[:, i].min():.2f} ({per.min():.2f}–{per.max():.2f})"

        print(f"\n| µs per 1/120 s step | ours | MuJoCo, {opts.substeps} steps | ours / MuJoCo "
              "| MuJoCo, 1 step | ours / MuJoCo 1 step |")
        print("| --- | ---: | ---: | ---: | ---: | ---: |")
        for i, (name, _, _) in enumerate(CASES):
            print(f"| {name} | {rng(ours, i)} | {rng(theirs, i)} | {ratio(ours, theirs, i)} "
                  f"| {rng(singles, i)} | {ratio(ours, singles, i)} |")
        print("(times: minimum over the rounds, their range in brackets; ratios: of the minima, "
              "the range of the per-round ratios in brackets)")
        return 1 if fails else 0
    except AnchorError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
