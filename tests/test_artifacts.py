"""One rule for artifact names: artifact_path / reference_path build them, stem_of reads them back."""

import pytest

from roofopt.artifacts import artifact_path, beyondmimic_path, reference_path, sibling, stem_of


@pytest.mark.parametrize("stem", ["nailgun_17deg", "take.2024-05-01"])
def test_stem_of_inverts_every_artifact_name(tmp_path, stem):
    names = [artifact_path(tmp_path, stem, k) for k in ("annotation", "registered", "report", "taskspec", "gaps_plot")]
    names += [reference_path(tmp_path, stem, "C"), beyondmimic_path(tmp_path, stem, "C")]
    names += [tmp_path / f"{stem}.txt.gz", tmp_path / f"{stem}.jsonl"]
    assert [stem_of(p) for p in names] == [stem] * len(names)


def test_names_and_errors(tmp_path):
    assert reference_path(tmp_path, "clip", "B").name == "clip.ref_B.npz"
    assert beyondmimic_path(tmp_path, "clip", "C").name == "clip.C.beyondmimic50.npz"
    assert sibling(tmp_path / "clip.ref_C.npz", "taskspec") == tmp_path / "clip.taskspec.npz"
    assert stem_of("motion_from_elsewhere.npz") == "motion_from_elsewhere"
    with pytest.raises(ValueError, match="unknown artifact kind"):
        artifact_path(tmp_path, "clip", "nope")
    with pytest.raises(ValueError, match="variant name"):
        reference_path(tmp_path, "clip", "C.npz")
