from pathlib import Path

import pytest

from pkda_datagen.errors import ManifestError
from pkda_datagen.manifest import load_manifest


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "m.yaml"
    path.write_text(text)
    return path


def test_defaults_merge_and_overrides(tmp_path):
    m = load_manifest(
        write(
            tmp_path,
            """
defaults:
  hand: adroit
  control: {control_rate_hz: 100}
  retarget: {w_palm: 0.01}
entries:
  - id: a
    source: {kind: grab-myodm, task: mug_drink3}
  - source: {kind: grab-myodm, task: cup_pour1}
    retarget: {w_smooth: 0.5}
    seed: 3
""",
        )
    )
    assert [e.id for e in m.entries] == ["a", "cup_pour1"]
    a, b = m.entries
    assert a.settings.control.control_rate_hz == 100 and b.settings.control.control_rate_hz == 100
    assert b.settings.retarget.w_palm == 0.01 and b.settings.retarget.w_smooth == 0.5
    assert a.settings.retarget.w_smooth != 0.5 and b.settings.seed == 3
    assert m.output == (tmp_path / "pkda_out" / "m").resolve()


def test_typo_in_entry_names_entry_field_and_valid_choices(tmp_path):
    m = load_manifest(
        write(
            tmp_path,
            """
entries:
  - id: good
    source: {kind: grab-myodm, task: mug_drink3}
  - id: typo
    source: {kind: grab-myodm, task: mug_drink3}
    retarget: {w_plam: 0.1}
""",
        )
    )
    assert [e.id for e in m.entries] == ["good"]
    (bad,) = m.invalid
    text = " ".join(bad.problems)
    assert "entries[1] (id 'typo')" in text and "retarget.w_plam" in text
    assert "did you mean w_palm" in text and "valid fields" in text


def test_unknown_hand_and_kind(tmp_path):
    m = load_manifest(
        write(
            tmp_path,
            """
entries:
  - id: h
    hand: adroid
    source: {kind: grab-myodm, task: mug_drink3}
  - id: k
    source: {kind: grab_myodm, task: mug_drink3}
""",
        )
    )
    problems = {b.id: " ".join(b.problems) for b in m.invalid}
    assert "unknown hand 'adroid'" in problems["h"] and "adroit, allegro, leap" in problems["h"]
    assert "did you mean 'grab-myodm'" in problems["k"] and "valid kinds" in problems["k"]
    assert m.entries == []


def test_bad_value_type(tmp_path):
    m = load_manifest(
        write(
            tmp_path,
            """
entries:
  - id: v
    source: {kind: grab-myodm, task: mug_drink3}
    control: {control_rate_hz: fast}
""",
        )
    )
    assert "control.control_rate_hz" in m.invalid[0].problems[0]


def test_whole_file_errors(tmp_path):
    with pytest.raises(ManifestError, match="not valid YAML"):
        load_manifest(write(tmp_path, "entries: [unclosed"))
    with pytest.raises(ManifestError, match="unknown top-level key"):
        load_manifest(write(tmp_path, "entries: []\nentires: []"))
    with pytest.raises(ManifestError, match="non-empty list"):
        load_manifest(write(tmp_path, "entries: []"))
    with pytest.raises(ManifestError, match="defaults.*retarget.w_plam"):
        load_manifest(
            write(
                tmp_path,
                "defaults: {retarget: {w_plam: 1}}\nentries: [{source: {kind: demo, path: x.npz}}]",
            )
        )
    with pytest.raises(ManifestError, match="does not exist"):
        load_manifest(tmp_path / "nope.yaml")


def test_duplicate_ids_and_relative_demo_path(tmp_path):
    m = load_manifest(
        write(
            tmp_path,
            """
entries:
  - {id: same, source: {kind: demo, path: a.npz}}
  - {id: same, source: {kind: demo, path: b.npz}}
""",
        )
    )
    assert [e.id for e in m.entries] == ["same"]
    assert "duplicate" in m.invalid[0].problems[0]
    assert m.entries[0].source.path == tmp_path / "a.npz"


def test_quickstart_manifest_is_valid():
    m = load_manifest(Path(__file__).resolve().parents[1] / "manifests" / "quickstart.yaml")
    assert len(m.entries) == 2 and not m.invalid
    assert all(e.settings.hand == "adroit" for e in m.entries)


def test_the_driver_reads_a_manifest_without_the_simulation_libraries():
    """The driver validates and plans before its workers start: importing the manifest and the
    runner must not pull in trimesh or scipy (about 0.7 s here), which only the stages need."""
    import subprocess
    import sys

    code = (
        "import sys, pkda_datagen.manifest, pkda_datagen.runner; "
        "print(sorted({m.split('.')[0] for m in sys.modules} & {'trimesh', 'scipy', 'rerun'}))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]", done.stdout


def test_entries_writing_one_dataset_must_agree_on_its_feature_layout(tmp_path):
    """LeRobot declares a dataset's features from its first episode, so an entry that would write
    another layout into the same dataset (here the time in the environment state, and no cameras)
    is reported with the field, both values and the entry it differs from, before any work."""
    m = load_manifest(
        write(
            tmp_path,
            """
defaults:
  hand: adroit
entries:
  - {id: a, source: {kind: grab-myodm, task: mug_drink3}}
  - {id: b, source: {kind: grab-myodm, task: cup_pour1}, export: {time_in_environment_state: true}}
  - {id: c, source: {kind: grab-myodm, task: cup_pour1}, export: {camera: false}}
  - {id: d, source: {kind: grab-myodm, task: cup_pour1}, control: {control_rate_hz: 100},
     export: {time_in_environment_state: true}}
  - {id: e, source: {kind: grab-myodm, task: cup_pour1}, export: {lerobot: false, camera: false}}
""",
        )
    )
    assert [e.id for e in m.entries] == ["a", "d", "e"]  # another rate is another dataset
    problems = {x.id: x.problems for x in m.invalid}
    assert sorted(problems) == ["b", "c"]
    (b,) = problems["b"]
    assert "field 'export.time_in_environment_state': True differs from False" in b
    assert "entries[0] (id 'a')" in b and "adroit_50hz" in b
    assert any("field 'export.cameras': []" in p for p in problems["c"])


def test_a_dataset_layout_ignores_what_does_not_change_its_features(tmp_path):
    """Without cameras, use_videos writes nothing; entries may differ in it (and in their seeds)."""
    m = load_manifest(
        write(
            tmp_path,
            """
defaults:
  export: {camera: false}
entries:
  - {id: a, source: {kind: grab-myodm, task: mug_drink3}, export: {use_videos: false}}
  - {id: b, source: {kind: grab-myodm, task: cup_pour1}, seed: 4}
  - {id: c, source: {kind: grab-myodm, task: cup_pour1}, export: {repo_prefix: other}}
""",
        )
    )
    assert [e.id for e in m.entries] == ["a", "b"]
    ((c,),) = [x.problems for x in m.invalid]
    assert "field 'export.repo_prefix': 'other' differs from 'pkda'" in c
