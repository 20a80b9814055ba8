"""Fast paths equal their definitions (issue 7 performance work).

- ``barlift.sims.frames.nb_*`` (numba, used by the X-Cell output kernel) against the numpy
  definitions of :mod:`barlift.sims.frames`, for random and special (signed-zero) inputs: the
  scalar maps bit for bit; the two that numpy evaluates through BLAS (``quat_to_matrix``'s
  norm, ``R @ v``) to rounding (bit for bit on x86-64 OpenBLAS, whose fused multiply-adds the
  numba versions reproduce).
- ``XCell.state()`` (one njit call) against the same state built with the frames functions.
- ``Payload.advance`` (the payload node's path) against ``Payload.step``: the same numbers.
- ``Plan.topic_needed`` (residue table) against the needed-stamp rule evaluated directly.
- The recorder's ``FastMessages`` (one message or a batch) writes the same MCAP bytes as ``Writer.add_message``.
- ``freeze_heap`` (:mod:`barlift.bus.gcpolicy`) moves what is alive to the collector's permanent
  generation, leaves cycles made afterwards collectable, ``thaw_heap`` undoes it, and
  ``BARLIFT_GC_FREEZE=0`` turns both off.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from barlift.sims import frames as F

EPS = np.finfo(float).eps


def _bits(x) -> bytes:
    return np.asarray(x, dtype=float).tobytes()


def _quats(rng, n):
    special = [0.0, -0.0, 1.0, -1.0, math.sqrt(0.5), -math.sqrt(0.5), 0.5]
    qs = [np.array(q) for q in itertools.product(special, repeat=4) if any(q)]
    for k in range(n):
        q = rng.normal(size=4)
        qs.append(q / np.linalg.norm(q) if k % 2 else q * rng.uniform(0.2, 3.0))
    return qs


def test_numba_frames_equal_the_definitions():
    rng = np.random.default_rng(11)
    vecs = [np.zeros(3), -np.zeros(3), np.array([0.0, -0.0, 1.0])]
    for q in _quats(rng, 3000):
        # scalar maps: bit for bit (same operations, same order)
        assert _bits(F.nb_attitude(*q)) == _bits(F.attitude(q))
        assert _bits(F.nb_quat_mul(*q, *q[::-1])) == _bits(F.quat_mul(q, q[::-1]))
        assert _bits(F.nb_yaw(F.nb_yaw_of_quaternion(*q))) == _bits(F.yaw(F.yaw_of_quaternion(q)))
        e = F.quat_to_euler(q)
        assert _bits(F.nb_quat_to_euler(*q)) == _bits(e)
        assert _bits(F.nb_euler_to_quat(*e)) == _bits(F.euler_to_quat(*e))
        # through numpy's BLAS: to rounding
        R = F.quat_to_matrix(q)
        Rn = F.nb_quat_to_matrix(*q)
        np.testing.assert_allclose(Rn, R, rtol=0, atol=8 * EPS)
        assert F.nb_norm4(*q) == pytest.approx(np.linalg.norm(q), rel=4 * EPS)
        for v in vecs + [rng.normal(size=3) * rng.uniform(0.01, 100)]:
            assert _bits(F.nb_world_vec(*v)) == _bits(F.world_vec(v))
            assert _bits(F.nb_body_vec(*v)) == _bits(F.body_vec(v))
            np.testing.assert_allclose(F.nb_matvec3(R, *v), R @ v, rtol=0, atol=8 * EPS * np.abs(v).sum())
    for a in [*rng.uniform(-40, 40, 2000), math.pi, -math.pi, 0.0, -0.0, 3 * math.pi, 2 * math.pi]:
        assert _bits(F.nb_wrap_pi(a)) == _bits(F.wrap_pi(a))


def _state_via_frames(m) -> dict:
    x = m.x
    q = x[6:10]
    R = F.quat_to_matrix(q)
    return {
        "position": F.world_vec(x[0:3]).tolist(),
        "velocity": F.world_vec(R @ x[3:6]).tolist(),
        "quaternion": F.attitude(q).tolist(),
        "angular_velocity": F.body_vec(x[10:13]).tolist(),
        "yaw": F.yaw(F.yaw_of_quaternion(q)),
        "acceleration": F.world_vec(m.out[0:3]).tolist(),
        "rotor_speed": float(x[15]),
        "attach_point": F.world_vec(m.out[3:6]).tolist(),
        "attach_velocity": F.world_vec(m.out[6:9]).tolist(),
    }


def test_xcell_state_equals_the_frames_definition():
    from barlift.sims.xcell import XCell, XCellParams

    m = XCell(XCellParams(), rho=1.151, g=9.7917, position=[1.0, 2.0, 10.0], velocity=[0.0, 0.0, 0.0],
              yaw=0.3, attach_offset=0.25)
    rng = np.random.default_rng(3)
    x0 = m.x.copy()
    for _ in range(500):
        x = x0 + rng.normal(size=x0.size) * rng.uniform(0.0, 3.0)
        x[6:10] /= np.linalg.norm(x[6:10])
        m.x = x
        m.out[:] = rng.normal(size=m.out.size) * 10.0
        got, ref = m.state(), _state_via_frames(m)
        assert set(got) == set(ref)
        for k in ref:
            np.testing.assert_allclose(got[k], ref[k], rtol=0, atol=16 * EPS * (1.0 + np.abs(ref[k]).max()), err_msg=k)
            # the frame maps are exact: same signs (of zeros, too) except through BLAS rounding
            if k not in ("velocity",):
                assert _bits(got[k]) == _bits(ref[k]) or k == "yaw", k


def test_payload_advance_equals_step():
    from barlift.sims.payload import (
        U_ATT,
        U_ATTV,
        U_PLAT,
        U_REF,
        U_REFV,
        U_WIND,
        Payload,
        PayloadParams,
        input_size,
    )

    a, b = (Payload(PayloadParams(), rho=1.151, g=9.7917) for _ in range(2))
    att = np.array([[0.0, -2.0, 10.0], [0.0, 2.0, 10.0]])
    for p in (a, b):
        p.reset(att, shape="straight")
    attv = np.array([[0.1, 0.0, 0.05], [0.1, 0.02, 0.05]])
    plat = np.array([[0.0, -1.0, 0.4, 1.5, 0.1, 0.0, 0.0], [0.0, 1.0, 0.4, 1.5, 0.1, 0.0, 0.0]])
    wind = np.array([1.0, 0.0, 0.0])
    lay = Payload.output_layout(a.nc, 2)
    for _ in range(20):
        ref_pos = att + attv * 0.003
        o = a.step(0.003, att, attv, plat, wind, ref_pos=ref_pos, ref_vel=attv)
        u = np.empty(input_size(2))
        u[U_ATT:U_ATTV], u[U_ATTV:U_REF], u[U_WIND:U_PLAT], u[U_PLAT:] = att.ravel(), attv.ravel(), wind, plat.ravel()
        u[U_REF:U_REFV], u[U_REFV:U_WIND] = att.ravel(), attv.ravel()  # the UAVs at the start: ref_pos + ref_vel dt
        buf = b.advance(0.003, u)
        assert _bits(buf[0:6]) == _bits(o.attach_force) and _bits(buf[6:12]) == _bits(o.attach_point)
        assert _bits(buf[12:27]) == _bits(np.concatenate([o.bar_ends.ravel(), o.bar_end_velocities.ravel(), o.bar_center]))
        assert _bits(buf[27:31]) == _bits([o.bar_yaw, o.bar_pitch, o.alpha, o.alpha_dot])
        assert _bits(buf[lay["cn"]:lay["gr"]]) == _bits(o.contact_force)
        assert _bits(buf[lay["cb"]:]) == _bits(o.cables)
        att = att + attv * 0.003
    assert _bits(a.pos) == _bits(b.pos) and _bits(a.vel) == _bits(b.vel)
    u[U_ATTV + 4] = np.nan
    with pytest.raises(ValueError, match="attach_vel"):
        b.advance(0.003, u)


def test_topic_needed_table_equals_the_rule():
    from barlift.bus.engine import NodeSpec, Plan, StampMap, needed, recorded

    rng = np.random.default_rng(5)
    for _ in range(30):
        pp = int(rng.integers(1, 12))
        cons = [int(rng.integers(1, 40)) for _ in range(int(rng.integers(0, 4)))]
        rec = int(rng.integers(pp, 50)) if rng.random() < 0.7 else None
        nodes = {"p": NodeSpec("p", pp, {}, {"x": object}, {}, {})}
        for i, pc in enumerate(cons):
            nodes[f"c{i}"] = NodeSpec(f"c{i}", pc, {"x": object}, {}, {}, {})
        plan = Plan(tick=0.001, end=10_000, nodes=nodes, producers={"x": ("p", pp)},
                    consumers={"x": [(f"c{i}", pc) for i, pc in enumerate(cons)]},
                    record={"x": rec} if rec else {})
        for s in range(0, 3000, pp):
            direct = (rec is not None and needed(s, pp, rec)) or any(needed(s, pp, pc) for pc in cons)
            assert plan.topic_needed("x", s) == direct, (pp, cons, rec, s)
            assert plan.stamp_map("x", recorded)(s) == (rec is not None and needed(s, pp, rec))
        # the untabulated path (the table would be too long) gives the same answers
        big = StampMap(plan, "x", lambda u, r: (u, r))
        big.table = None
        for s in range(0, 600, pp):
            assert big(s) == plan.stamp_users("x", s)


def test_fast_mcap_messages_write_the_same_bytes(tmp_path):
    from mcap.writer import CompressionType, Writer

    from barlift.bridges.recorder import FastMessages

    outs = []
    for fast in (False, True, "many"):
        path = tmp_path / f"f{fast}.mcap"
        with open(path, "wb") as f:
            w = Writer(f, compression=CompressionType.ZSTD, chunk_size=2048)
            w.start(profile="", library="test")
            sid = w.register_schema("s", "jsonschema", b"{}")
            cids = [w.register_channel(f"t{i}", "json", sid) for i in range(3)]
            assert FastMessages.available(w)
            fm = FastMessages(w)
            batch = []
            for k in range(600):
                data = (b'{"k":%d,"v":"' % k) + b"x" * (k % 97) + b'"}'
                cid, t, seq = cids[k % 3], 1000 * (k // 2), k // 3
                if fast == "many":  # batches of 1 to 12 messages, several chunks (2 KiB) apart
                    batch.append((cid, t, data, seq))
                    if len(batch) > k % 13:
                        fm.add_many(batch)
                        batch = []
                elif fast:
                    fm.add(cid, t, data, seq)
                else:
                    w.add_message(cid, log_time=t, data=data, publish_time=t, sequence=seq)
            fm.add_many(batch)
            w.finish()
        outs.append(path.read_bytes())
    assert outs[0] == outs[1] == outs[2]


@pytest.mark.parametrize("env", ["1", "0"])
def test_freeze_heap_freezes_the_heap_and_thaw_heap_undoes_it(env):
    import os
    import subprocess
    import sys

    code = ("import gc, weakref\nfrom barlift.bus.gcpolicy import freeze_heap\n"
            "keep = [[i] for i in range(1000)]\nfreeze_heap()\nfrozen = gc.get_freeze_count()\n"
            "class C: pass\nc = C(); c.me = c; w = weakref.ref(c); del c\ngc.collect()\n"
            "from barlift.bus.gcpolicy import thaw_heap\nthaw_heap()\n"
            "print(frozen, w() is None, gc.get_freeze_count())\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True,
                         env=dict(os.environ, BARLIFT_GC_FREEZE=env)).stdout.split()
    frozen, collected, after_thaw = int(out[0]), out[1] == "True", int(out[2])
    assert collected  # a reference cycle made after the freeze is collected
    assert after_thaw == 0  # thaw_heap: nothing frozen any more
    if env == "1":
        assert frozen >= 1000  # at least the thousand lists alive at the call
    else:
        assert frozen == 0
