"""Support / knee inference on constructed trajectories, and the TaskSpec artifact."""

import numpy as np
import pytest

from roofopt.geometry import Roof
from roofopt.semantics import (SemanticsConfig, TaskSpec, build_task_spec, fill_gaps, infer_knee_contact,
                               infer_support, mask_to_intervals, remove_short)

FPS = 30.0


def step_trajectory(roof, x_stops, hold_s=1.0, move_s=0.5):
    """A sole centre that stands still at each x in ``x_stops`` and moves between them
    (with a swing lift), on the supporting surface."""
    pts = []
    for i, x in enumerate(x_stops):
        n_hold = int(hold_s * FPS)
        pts += [[x, 0.1, 0.0]] * n_hold
        if i + 1 < len(x_stops):
            n_move = int(move_s * FPS)
            s = (1 - np.cos(np.linspace(0, np.pi, n_move + 2)[1:-1])) / 2
            for u in s:
                pts.append([x + u * (x_stops[i + 1] - x), 0.1, 0.08 * np.sin(np.pi * u)])
    p = np.array(pts, float)
    p[:, 2] += roof.surface_height(p[:, :2])
    return p


def test_support_segments_on_floor_then_roof():
    roof = Roof.platform(17.0)
    p = step_trajectory(roof, [-0.6, -0.2, 0.3, 0.8])
    segs = infer_support(p, FPS, roof)
    assert [s.surface for s in segs] == ["floor", "floor", "roof", "roof"]
    # each hold of 30 frames is found, give or take the smoothing window at its ends
    for s, start in zip(segs, [0, 45, 90, 135]):
        assert abs(s.start - start) <= 4 and 24 <= s.end - s.start <= 36


def test_short_interruptions_filled_and_short_intervals_removed():
    m = np.zeros(40, bool)
    m[0:10] = m[12:25] = True   # gap of 2 frames -> filled
    m[30:32] = True             # 2-frame interval -> removed
    filled = fill_gaps(m, 3)
    assert mask_to_intervals(filled) == [(0, 25), (30, 32)]
    assert mask_to_intervals(remove_short(filled, 5)) == [(0, 25)]


def test_fast_foot_is_never_support():
    roof = Roof.platform(9.0)
    t = np.arange(90) / FPS
    p = np.stack([-1 + 1.0 * t, 0.1 + 0 * t, 0.05 + 0 * t], axis=1)  # 1 m/s glide
    assert infer_support(p, FPS, roof) == []


def test_knee_contact_needs_near_slow_and_long():
    roof = Roof.platform(17.0)
    T = 90
    xy = np.tile([[0.8, 0.0]], (T, 1))
    p = np.concatenate([xy, roof.surface_height(xy)[:, None] + 0.01], axis=1)
    p[:20, 2] += np.linspace(0.3, 0.0, 20)     # approach
    iv = infer_knee_contact(p, FPS, roof)
    assert len(iv) == 1 and 15 <= iv[0][0] <= 25 and iv[0][1] == T
    high = p.copy()
    high[:, 2] += 0.2
    assert infer_knee_contact(high, FPS, roof) == []
    short = p.copy()
    short[40:, 2] += 0.3
    cfg = SemanticsConfig(knee_min_duration_s=1.0)
    assert infer_knee_contact(short, FPS, roof, cfg) == []


def test_a_knee_that_hovers_between_two_rests_knelt_all_the_while():
    """Resting, then 11 cm up for 0.3 s (past the 10 cm contact gap, within the 12 cm release),
    then resting: one contact. 20 cm up instead: two."""
    roof = Roof.platform(17.0)
    T = 90
    xy = np.tile([[0.8, 0.0]], (T, 1))
    p = np.concatenate([xy, roof.surface_height(xy)[:, None] + 0.01], axis=1)
    hover, lift = p.copy(), p.copy()
    hover[36:54, 2] += 0.10
    lift[36:54, 2] += 0.19
    assert infer_knee_contact(hover, FPS, roof) == [(0, T)]
    two = infer_knee_contact(lift, FPS, roof)
    assert len(two) == 2 and two[0][0] == 0 and two[1][1] == T


def test_a_knee_contact_starts_where_the_knee_is_down_not_where_it_comes_within_reach():
    """A knee going down slowly (0.1 m/s, under the speed gate) from 9 cm to 1 cm and resting
    there: found within the 10 cm gap, the contact starts once the knee is within 2 cm of its
    resting height (3 cm up), not at 9 cm."""
    roof = Roof.platform(17.0)
    T = 90
    xy = np.tile([[0.8, 0.0]], (T, 1))
    p = np.concatenate([xy, roof.surface_height(xy)[:, None] + 0.01], axis=1)
    p[:24, 2] += np.linspace(0.08, 0.0, 24)                 # 0.1 m/s for 0.8 s
    (s, e), = infer_knee_contact(p, FPS, roof)
    assert e == T
    # within 2 cm of the rest (3 cm up) from frame 18; without the edge rule the contact starts at 0
    assert 15 <= s <= 19


def test_task_spec_from_annotation_round_trip(tmp_path):
    roof = Roof.platform(17.0)
    p = step_trajectory(roof, [0.3, 0.3])
    sole = {"left": p, "right": p + [0, -0.2, 0]}
    knee = {k: v + [0, 0, 0.4] for k, v in sole.items()}
    ann = {"task": "nailgun", "work_phases_s": [[0.5, 1.5]], "target_clearance_m": 0.25, "task_hand": "right"}
    spec = build_task_spec(sole, knee, FPS, roof, ann)
    assert spec.d_w_m == 0.25 and spec.task_hands == ("right",) and spec.safe_hands == ("right",)
    assert np.flatnonzero(spec.work_mask)[[0, -1]].tolist() == [15, 45]  # 0.5 s .. 1.5 s inclusive
    # safety = work padded by the approach/retraction time
    assert spec.safety_mask.sum() > spec.work_mask.sum()
    back = TaskSpec.load(spec.save(tmp_path / "spec.npz"))
    assert np.array_equal(back.work_mask, spec.work_mask) and back.support == spec.support
    with pytest.raises(ValueError, match="outside the clip"):
        build_task_spec(sole, knee, FPS, roof, {**ann, "work_phases_s": [[50.0, 51.0]]})
    with pytest.raises(ValueError, match="target_clearance_m"):
        build_task_spec(sole, knee, FPS, roof, {"task": "nailgun", "work_phases_s": [[0.5, 1.0]]})


# ----------------------------------------------------------------------------- support anchors

from roofopt import g1  # noqa: E402
from roofopt.semantics import (SupportSegment, infer_hand_contact, resolve_support,  # noqa: E402
                               support_anchor)

SOLE_B = g1.robot_points().sole_points["left_ankle_roll_link"]     # x -0.05..0.12 in the foot frame


def _sole_at(x0: float, z: float, y0: float = 0.0) -> np.ndarray:
    """The sole points of a level foot, unrotated, with its frame origin at (x0, y0)."""
    return np.column_stack([SOLE_B[:, 0] + x0, SOLE_B[:, 1] + y0, np.full(5, z)])


def test_a_foot_over_the_edge_is_anchored_by_the_part_of_its_sole_on_the_surface():
    # a flat 20 cm box top, x in [0, 2.44]; the toes 10 cm past its far edge: more than the
    # 8 cm slide, so the sole is clipped at the edge
    roof = Roof.platform(0.0, low_edge_height_m=0.2)
    med = _sole_at(2.44 - 0.12 + 0.10, 0.2)
    a = support_anchor(med, SOLE_B, "roof", roof)
    assert a.contact == "clipped" and a.surface == "roof"
    assert roof.in_footprint(a.anchor_W).all()
    np.testing.assert_allclose(a.anchor_W[:, 2], 0.2, atol=1e-9)
    # the heel points were on the box and stay where they were
    np.testing.assert_allclose(a.anchor_W[:2], med[:2], atol=1e-9)
    np.testing.assert_allclose(a.points_B[:2], SOLE_B[:2])
    # the toe and centre points move back to the edge (within the 1 cm sampling), in the foot frame too
    assert np.all((a.anchor_W[2:, 0] <= 2.44) & (a.anchor_W[2:, 0] >= 2.43 - 1e-9))
    np.testing.assert_allclose(a.points_B[2:, 0] + (2.44 - 0.12 + 0.10), a.anchor_W[2:, 0], atol=1e-9)
    # 7 cm past the edge: slid back wholly onto the top instead
    slid = support_anchor(_sole_at(2.44 - 0.12 + 0.07, 0.2), SOLE_B, "roof", roof)
    assert slid.contact == "slid" and 0.065 <= slid.shift_m <= 0.08
    assert support_anchor(_sole_at(1.0, 0.2), SOLE_B, "roof", roof).contact == "flat"


def test_a_foot_on_no_surface_is_off_and_a_foot_on_the_other_surface_is_reassigned():
    roof = Roof.platform(0.0, low_edge_height_m=0.2)
    # beyond the box, 50 cm above the floor: on no surface
    air = support_anchor(_sole_at(3.0, 0.5), SOLE_B, "roof", roof)
    assert air.contact == "off"
    # assigned to the box but standing on the floor beside it: the floor
    floor = support_anchor(_sole_at(3.0, 0.01), SOLE_B, "roof", roof)
    assert floor.surface == "floor" and floor.contact == "flat"
    np.testing.assert_allclose(floor.anchor_W[:, 2], 0.0, atol=1e-12)


def test_a_still_foot_well_above_its_surface_is_brought_down_one_below_it_is_not():
    """25 cm above a flat 20 cm box top (a scaled walk that ends in the air): a support
    anchored on the top. 25 cm under a 40 cm top (inside the box, 15 cm above the floor):
    on no surface."""
    roof = Roof.platform(0.0, low_edge_height_m=0.2)
    above = support_anchor(_sole_at(1.0, 0.45), SOLE_B, "roof", roof)
    assert above.surface == "roof" and above.contact == "flat"
    np.testing.assert_allclose(above.anchor_W[:, 2], 0.2, atol=1e-9)
    assert support_anchor(_sole_at(1.0, 0.55), SOLE_B, "roof", roof).contact == "off"      # 35 cm up
    high = Roof.platform(0.0, low_edge_height_m=0.4)
    assert support_anchor(_sole_at(1.0, 0.15), SOLE_B, "roof", high).contact == "off"      # 25 cm under


def test_resolve_support_records_clipped_points_and_the_spec_keeps_them(tmp_path):
    roof = Roof.platform(0.0, low_edge_height_m=0.2)
    T = 30
    sole_W = {"left": np.repeat(_sole_at(2.42, 0.2)[None], T, 0), "right": np.repeat(_sole_at(1.0, 0.2, -0.2)[None], T, 0)}
    sole_B = {"left": SOLE_B, "right": SOLE_B}
    segs = resolve_support([SupportSegment("left", 0, T, "roof"), SupportSegment("right", 0, T, "roof")],
                           sole_W, sole_B, roof)
    assert [s.contact for s in segs] == ["clipped", "flat"]
    assert segs[1].points_B is None and np.shape(segs[0].points_B) == (5, 3)
    spec = TaskSpec("test", FPS, T, segs, {}, np.zeros(T, bool), np.ones(T, bool), None, (), ("left", "right"),
                    hand_contact={"left": [(5, 20)]})
    back = TaskSpec.load(spec.save(tmp_path / "spec.npz"))
    assert back.support == segs and back.hand_contact == {"left": [(5, 20)]}
    assert back.hand_contact_mask("left").sum() == 15 and not back.hand_contact_mask("right").any()


def test_hand_contact_needs_a_slow_palm_at_the_surface_for_long_enough():
    roof = Roof.platform(17.0)
    t = np.arange(90) / FPS
    on_roof = np.stack([0.8 + 0 * t, 0.1 + 0 * t, 0 * t], axis=1)
    on_roof[:, 2] = roof.surface_height(on_roof[:, :2]) + 0.03      # palm centre 3 cm above the roof
    away = on_roof[-1] + np.outer(np.arange(1, 31) / FPS, [0.0, 0.0, 1.0])   # then lifted at 1 m/s
    iv = infer_hand_contact(np.concatenate([on_roof, away]), FPS, roof)
    assert len(iv) == 1 and iv[0][0] == 0 and abs(iv[0][1] - 90) <= 4
    high = on_roof + [0.0, 0.0, 0.20]
    assert infer_hand_contact(high, FPS, roof) == []
    assert infer_hand_contact(on_roof[:9], FPS, roof) == []          # 0.3 s < 0.4 s
    # on the floor counts too (a hand braced on the ground)
    assert infer_hand_contact(np.column_stack([-0.5 + 0 * t, 0 * t, 0.03 + 0 * t]), FPS, roof) == [(0, 90)]


def test_support_on_a_gable_names_the_slope_and_lies_on_its_plane():
    roof = Roof.gable(17.0)                       # ridge at x = 2.44, back slope beyond
    T = 30
    feet = {}
    for foot, x in (("left", 1.0), ("right", 3.4)):
        sole = _sole_at(x, 0.0, 0.1 if foot == "left" else -0.1)
        sole[:, 2] = roof.surface_height(sole[:, :2])
        feet[foot] = np.repeat(sole[None], T, 0)
    segs = [SupportSegment(f, 0, T, "roof") for f in feet]
    out = resolve_support(segs, feet, {"left": SOLE_B, "right": SOLE_B}, roof)
    front, back = roof.region_at(np.array([[1.0, 0.1, 1.0], [3.4, -0.1, 1.0]]))
    assert [s.region for s in out] == [int(front), int(back)] and front != back
    assert [s.contact for s in out] == ["flat", "flat"]
    a = support_anchor(feet["right"][0], SOLE_B, "roof", roof)
    np.testing.assert_allclose(roof.signed_gap(a.anchor_W), 0.0, atol=1e-9)    # on the back slope's plane


def test_annotated_hand_contacts_and_a_piece_of_a_split_take():
    roof = Roof.platform(17.0)
    p = step_trajectory(roof, [0.3, 0.3])                      # 2.5 s standing on the roof
    sole = {"left": p, "right": p + [0, -0.2, 0]}
    knee = {k: v + [0, 0, 0.4] for k, v in sole.items()}
    palm = {}
    for k, v in sole.items():                                  # palms 3 cm over the roof, still: contacts
        q = v + [0.3, 0.0, 0.0]
        q[:, 2] = roof.surface_height(q[:, :2]) + 0.03
        palm[k] = q
    ann = {"task": "climbing", "hand_contact_s": {"left": [[0.5, 1.0]]}}
    spec = build_task_spec(sole, knee, FPS, roof, ann, palm_W=palm)
    assert spec.hand_contact["left"] == [(15, 31)]                # given: 0.5 s .. 1.0 s inclusive
    assert spec.hand_contact["right"] == [(0, len(p))]            # inferred: the whole still clip
    off = build_task_spec(sole, knee, FPS, roof, {**ann, "infer_hand_contact": False}, palm_W=palm)
    assert list(off.hand_contact) == ["left"]
    with pytest.raises(ValueError, match="bad left hand contact interval"):
        build_task_spec(sole, knee, FPS, roof, {"task": "climbing", "hand_contact_s": {"left": [[1.0, 0.5]]}},
                        palm_W=palm)
    # the same annotation read by the piece of a take that starts 10 s in: times are the take's
    work = {"task": "nailgun", "work_phases_s": [[10.5, 11.5], [30.0, 31.0]], "target_clearance_m": 0.25}
    piece = build_task_spec(sole, knee, FPS, roof, work, piece_start_s=10.0)
    assert np.flatnonzero(piece.work_mask)[[0, -1]].tolist() == [15, 45]
    with pytest.raises(ValueError, match="outside the clip"):      # a whole take: a phase beyond it is an error
        build_task_spec(sole, knee, FPS, roof, work)
