"""The batch CLI ``scripts/bake.py``: headless bakes, JSON summary, bad inputs, shards, jobs.

The CLI runs as a subprocess with this interpreter (the ``bpy`` module), exactly as a user runs
it; the outputs are then opened in-process and read through the attribute layout.
"""

import hashlib
import json
import os
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPTS = os.path.join(ROOT, "scripts")
BAKE = os.path.join(SCRIPTS, "bake.py")
import bake as cli  # noqa: E402  (scripts/bake.py, on sys.path through conftest.py)


def run(*args, cwd=None):
    return subprocess.run([sys.executable, BAKE, *map(str, args)], capture_output=True, text=True,
                          cwd=cwd or ROOT, timeout=300)


def digest(path):
    with open(path, "rb") as fh:
        return hashlib.sha256(fh.read()).hexdigest()


def tree_state(folder):
    """{relative path: sha256} of every file under ``folder`` (to prove nothing changed)."""
    state = {}
    for base, _dirs, files in os.walk(folder):
        for name in files:
            path = os.path.join(base, name)
            state[os.path.relpath(path, folder)] = digest(path)
    return state


def error_line(done):
    lines = [ln for ln in done.stderr.splitlines() if ln.startswith("bake.py: error:")]
    assert len(lines) == 1, done.stderr
    return lines[0]


@pytest.fixture(scope="module")
def blend_dir(tmp_path_factory):
    """Tiny generated .blend files: a shadow scene, a second copy, a file without meshes."""
    import bpy

    import scenes

    folder = tmp_path_factory.mktemp("blends")
    scenes.shadow_scene(floor_cuts=4, sphere_segments=8)
    bpy.ops.wm.save_as_mainfile(filepath=str(folder / "shadow.blend"))
    bpy.ops.wm.save_as_mainfile(filepath=str(folder / "second.blend"))
    scene = scenes.reset()
    scenes.add_point_light(scene, "Lamp", (0, 0, 2), 0.1, 100.0)
    bpy.ops.wm.save_as_mainfile(filepath=str(folder / "nomesh.blend"))
    (folder / "notes.blend").write_text("not a blend file\n")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return folder


def read_bakes(path):
    """{object name: (transfer float32, meta)} of every baked mesh in ``path``, and the scene."""
    import bpy

    from prt_addon.blender import layout

    bpy.ops.wm.open_mainfile(filepath=str(path))
    out = {o.name: layout.read_transfer(o.data) for o in bpy.data.objects
           if o.type == "MESH" and layout.has_transfer(o.data)}
    return out, bpy.context.scene


def read_shells(path):
    """{object name: distance shells (E, K, n²) float32} of every baked mesh in ``path``."""
    import bpy

    from prt_addon.blender import layout

    bpy.ops.wm.open_mainfile(filepath=str(path))
    return {o.name: layout.read_shells(o.data)[0] for o in bpy.data.objects
            if o.type == "MESH" and layout.has_transfer(o.data)}


# --------------------------------------------------------------------------- argument handling


def test_blender_invocation_takes_options_after_double_dash_and_the_opened_file():
    argv = ["blender", "-b", "/data/shot.blend", "-P", "scripts/bake.py", "--", "-o", "/out",
            "--order", "3", "--samples", "8", "--objects", "Floor", "Sphere"]
    options, opened = cli.split_invocation(argv, inside_blender=True, opened_file="/data/shot.blend")
    assert options == argv[6:]
    args = cli.parse_bake_args(options, opened_file=opened)
    assert args.inputs == ["/data/shot.blend"]  # no input after "--": the file Blender opened
    assert (args.order, args.samples, args.objects, args.output) == (3, 8, ["Floor", "Sphere"], "/out")
    # Blender's own arguments (-b, -P) never reach the parser, and inputs after "--" win.
    options, opened = cli.split_invocation(argv[:6] + ["/data/b.blend", "--in-place"], inside_blender=True,
                                           opened_file="/data/shot.blend")
    args = cli.parse_bake_args(options, opened_file=opened)
    assert args.inputs == ["/data/b.blend"] and args.in_place
    # Without "--" inside Blender there are no options: the missing -o is reported.
    options, opened = cli.split_invocation(argv[:5], inside_blender=True, opened_file="/data/shot.blend")
    with pytest.raises(cli.CLIError, match="give -o OUT_DIR"):
        cli.parse_bake_args(options, opened_file=opened)


BLENDER_P = """
import json, sys
import bpy
sys.path.insert(0, {scripts!r})
import bake
bpy.ops.wm.open_mainfile(filepath={blend!r})           # what `blender -b IN.blend` does first
bake.inside_blender = lambda: True                      # a Blender executable has a binary_path
sys.argv = ["blender", "-b", {blend!r}, "-P", {script!r}, "--", "-o", {out!r}, "--samples", "8",
            "--json", {summary!r}]
bake.run_as_script()                                    # what `-P scripts/bake.py` runs
"""


def test_blender_p_path_end_to_end_on_the_bpy_module(blend_dir, tmp_path):
    # No Blender executable exists on these machines; this runs the in-Blender path of the
    # script for real on the bpy module: the file Blender opened is the input, the options come
    # after "--", the add-on is registered from this repository, and the output is baked.
    out, summary = tmp_path / "out", tmp_path / "summary.json"
    code = BLENDER_P.format(scripts=SCRIPTS, blend=str(blend_dir / "shadow.blend"), script=BAKE,
                            out=str(out), summary=str(summary))
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    entry = json.loads(summary.read_text())["files"][0]
    assert entry["input"] == str(blend_dir / "shadow.blend") and entry["output"] == str(out / "shadow.blend")
    assert entry["settings"]["samples"] == 8 and entry["rays"] > 0
    check = ("import bpy; bpy.ops.wm.open_mainfile(filepath=%r); "
             "print(sorted(a.name for a in bpy.data.objects['Floor'].data.attributes if a.name.startswith('prt_t')))"
             % str(out / "shadow.blend"))
    opened = subprocess.run([sys.executable, "-c", check], capture_output=True, text=True, timeout=120)
    assert opened.stdout.strip().splitlines()[-1] == "['prt_t0', 'prt_t1', 'prt_t2', 'prt_t3']", opened.stderr


def test_module_invocation_uses_everything_after_the_script():
    options, opened = cli.split_invocation(["scripts/bake.py", "a.blend", "-o", "o"], inside_blender=False)
    assert options == ["a.blend", "-o", "o"] and opened == ""


@pytest.mark.parametrize("options, message", [
    (["a.blend", "-o", "o", "--order", "0"], "order must be between 1 and 32, got 0"),
    (["a.blend", "-o", "o", "--samples", "many"], "samples must be an integer, got 'many'"),
    (["a.blend", "-o", "o", "--transfer", "GLOSSY"], "transfer must be one of"),
    (["a.blend", "-o", "o", "--bounces", "0"], "bounces must be between 1 and 16"),
    (["a.blend", "-o", "o", "--shells", "9"], "shells must be between 1 and 8, got 9"),
    (["a.blend", "-o", "o", "--jobs", "0"], "jobs must be at least 1"),
    (["a.blend", "-o", "o", "--shard", "3/2"], "0 ≤ i < N"),
    (["a.blend", "-o", "o", "--shard", "half"], "shard must look like i/N"),
    (["a.blend", "b.blend", "-o", "o", "--shard", "0/2"], "one input file at a time"),
    (["a.blend", "-o", "o", "--in-place"], "exclude each other"),
    (["a.blend"], "give -o OUT_DIR"),
    ([], "no input .blend file given"),
])
def test_bad_options_are_one_sentence(options, message):
    with pytest.raises(cli.CLIError) as info:
        cli.parse_bake_args(options)
    assert message in str(info.value) and "\n" not in str(info.value)
    assert info.value.code == 2


def test_atomic_write_leaves_the_target_untouched_when_writing_fails(tmp_path):
    target = tmp_path / "out.blend"
    target.write_bytes(b"previous bake")

    def crash(tmp):
        with open(tmp, "wb") as fh:
            fh.write(b"half a file")
        raise RuntimeError("crash in the middle of a save")

    with pytest.raises(RuntimeError):
        cli.atomic_write(str(target), crash)
    assert target.read_bytes() == b"previous bake"
    assert sorted(os.listdir(tmp_path)) == ["out.blend"]  # no temporary file left behind


def test_shard_rows_partition_the_receivers_in_order():
    class Piece:
        def __init__(self, rows):
            self.rows = np.asarray(rows)

    pieces = [Piece(np.arange(0, 7)), Piece(np.arange(10, 13)), Piece(np.arange(20, 30))]
    every = np.concatenate([p.rows for p in pieces])
    for count in (1, 2, 3, 7, 20, 25):
        parts = [cli.shard_rows(pieces, i, count) for i in range(count)]
        joined = np.concatenate([np.concatenate(p) for p in parts])
        assert np.array_equal(joined, every)  # each receiver exactly once, in order
        sizes = [sum(len(r) for r in p) for p in parts]
        assert max(sizes) - min(sizes) <= 1  # balanced


# --------------------------------------------------------------------------- headless bakes


@pytest.mark.slow
def test_cli_bakes_a_generated_file_with_attributes_preview_and_a_consistent_summary(blend_dir, tmp_path):
    source = blend_dir / "shadow.blend"
    before = digest(source)
    out = tmp_path / "out"
    summary = tmp_path / "summary.json"
    done = run(source, "-o", out, "--order", "3", "--samples", "16", "--json", summary)
    assert done.returncode == 0, done.stderr
    assert "Mrays/s" in done.stderr and "s left" in done.stderr  # the progress bar
    assert digest(source) == before  # the input is never written

    data = json.loads(summary.read_text())
    (entry,) = data["files"]
    assert entry["input"] == str(source) and entry["output"] == str(out / "shadow.blend")
    assert entry["settings"]["order"] == 3 and entry["settings"]["samples"] == 16
    names = {o["name"] for o in entry["objects"]}
    assert names == {"Floor", "Sphere"}  # every visible mesh by default
    for o in entry["objects"]:
        assert o["rays"] == (o["receivers"] - o["skipped"]) * 16
        assert o["backend"] == "embreex"
        assert o["vertices"] > 0 and o["seconds"] >= 0 and 0 <= o["stderr_mean_rel"] <= o["stderr_max_rel"]
    assert entry["rays"] == sum(o["rays"] for o in entry["objects"])

    bakes, scene = read_bakes(out / "shadow.blend")
    assert set(bakes) == {"Floor", "Sphere"}
    import bpy

    from prt_addon.blender import node_group, records

    for name, (transfer, meta) in bakes.items():
        assert transfer.shape == (len(bpy.data.objects[name].data.vertices), 9)
        assert (meta["order"], meta["samples"], meta["transfer"]) == (3, 16, "SHADOWED")
        assert np.all(np.isfinite(transfer)) and np.any(transfer != 0)
        ob = bpy.data.objects[name]
        assert records.RECORD_KEY in ob.keys()  # preview materials are in place
        assert any(n.name == node_group.GROUP_NODE for n in ob.active_material.node_tree.nodes)
    import prt_addon

    prt_addon.register()
    try:
        assert bpy.context.scene.prt.preview is True
    finally:
        prt_addon.unregister()


@pytest.mark.slow
def test_each_bad_input_exits_non_zero_with_its_message_and_touches_nothing(blend_dir, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "shadow.blend").write_bytes(b"an earlier output")
    cases = [
        ([blend_dir / "missing.blend"], "does not exist"),
        ([blend_dir / "notes.blend"], "is not a .blend file"),
        ([blend_dir / "nomesh.blend"], "has no mesh objects"),
        ([blend_dir / "shadow.blend", "--objects", "Floor", "Teapot"], "has no object named 'Teapot'"),
        ([blend_dir / "shadow.blend", "--objects", "Light"], "is a LIGHT, not a mesh"),
        ([blend_dir / "shadow.blend", "--order", "99"], "order must be between 1 and 32"),
        # a bad second input stops the run before the first is baked
        ([blend_dir / "shadow.blend", blend_dir / "nomesh.blend"], "has no mesh objects"),
    ]
    inputs_before = tree_state(blend_dir)
    outputs_before = tree_state(out)
    for options, message in cases:
        done = run(*options, "-o", out, "--samples", "4", "--json", tmp_path / "s.json")
        assert done.returncode != 0, options
        assert message in error_line(done), done.stderr
        assert "Traceback" not in done.stderr
        assert tree_state(blend_dir) == inputs_before
        assert tree_state(out) == outputs_before
        assert not (tmp_path / "s.json").exists()
    # writing next to the input without --in-place would overwrite it
    done = run(blend_dir / "shadow.blend", "-o", blend_dir, "--samples", "4")
    assert done.returncode != 0 and "would overwrite an input" in error_line(done)
    assert tree_state(blend_dir) == inputs_before


@pytest.mark.slow
def test_in_place_rewrites_the_input(blend_dir, tmp_path):
    import shutil

    source = tmp_path / "copy.blend"
    shutil.copy(blend_dir / "shadow.blend", source)
    done = run(source, "--in-place", "--order", "2", "--samples", "4", "--objects", "Floor")
    assert done.returncode == 0, done.stderr
    bakes, _ = read_bakes(source)
    assert set(bakes) == {"Floor"} and bakes["Floor"][1]["order"] == 2
    assert sorted(os.listdir(tmp_path)) == ["copy.blend"]  # no temp file or .blend1 backup


@pytest.mark.slow
def test_shards_merge_bit_identically_to_one_bake(blend_dir, tmp_path):
    source = blend_dir / "shadow.blend"
    common = ["--order", "4", "--samples", "32", "--seed", "5", "--shells", "3"]
    assert run(source, "-o", tmp_path / "single", *common, "--json", tmp_path / "s.json").returncode == 0
    shards = []
    entries = []
    for i in range(3):
        done = run(source, "-o", tmp_path / "shards", "--shard", f"{i}/3", *common, "--json", tmp_path / f"{i}.json")
        assert done.returncode == 0, done.stderr
        shards.append(tmp_path / "shards" / f"shadow.shard-{i}-of-3.npz")
        entries.append(json.loads((tmp_path / f"{i}.json").read_text())["files"][0])
    assert [e["shard"] for e in entries] == [[0, 3], [1, 3], [2, 3]]
    merged = tmp_path / "merged.blend"
    # a missing shard is refused and nothing is written
    done = run("merge", shards[0], shards[2], "-o", merged)
    assert done.returncode != 0 and "missing shard(s) [1] of 3" in error_line(done)
    assert not merged.exists()
    # the same shard twice is named as such, not as a missing one
    done = run("merge", shards[0], shards[0], shards[2], "-o", merged)
    assert done.returncode != 0 and "shard 0 of 3 is given twice" in error_line(done)
    assert not merged.exists()
    # the documented command on a fresh folder: -o and --json both make it
    done = run("merge", *shards, "-o", tmp_path / "fresh" / "a.blend", "--json", tmp_path / "fresh" / "a.json")
    assert done.returncode == 0, done.stderr
    assert sorted(os.listdir(tmp_path / "fresh")) == ["a.blend", "a.json"]
    done = run("merge", *reversed(shards), "-o", merged, "--json", tmp_path / "m.json")
    assert done.returncode == 0, done.stderr

    single, _ = read_bakes(tmp_path / "single" / "shadow.blend")
    joined, _ = read_bakes(merged)
    assert set(single) == set(joined) == {"Floor", "Sphere"}
    for name in single:
        a, meta_a = single[name]
        b, meta_b = joined[name]
        assert a.dtype == b.dtype == np.float32
        assert np.array_equal(a.view(np.uint32), b.view(np.uint32))  # bit for bit
        assert meta_a == meta_b and meta_a["layout_version"] == 2 and meta_a["shells"] == 3
    shells_single, shells_joined = read_shells(tmp_path / "single" / "shadow.blend"), read_shells(merged)
    for name in single:  # the distance shells merge bit for bit too
        assert np.array_equal(shells_single[name].view(np.uint32), shells_joined[name].view(np.uint32))
    summary = json.loads((tmp_path / "m.json").read_text())["files"][0]
    for o in summary["objects"]:
        assert o["rays"] == (o["receivers"] - o["skipped"]) * 32
    # The merge commits like a single bake: same totals, and per-object standard errors (from
    # the per-receiver estimates) exactly equal; skipped receivers are shared out per shard.
    alone = json.loads((tmp_path / "s.json").read_text())["files"][0]
    assert summary["rays"] == alone["rays"] == sum(e["rays"] for e in entries) > 0
    assert sum(e["rows"] for e in entries) == sum(o["receivers"] for o in alone["objects"])
    pairs = list(zip(alone["objects"], summary["objects"]))
    assert sum(a["skipped"] for a, _ in pairs) == sum(b["skipped"] for _, b in pairs)
    for a, b in pairs:
        assert (a["name"], a["receivers"], a["backend"]) == (b["name"], b["receivers"], b["backend"])
        assert (a["stderr_mean_rel"], a["stderr_max_rel"]) == (b["stderr_mean_rel"], b["stderr_max_rel"])
    import bpy

    import prt_addon

    read_bakes(merged)
    prt_addon.register()
    try:  # the panel's record of the last bake is the merged bake's report
        last = json.loads(bpy.context.scene.prt.last_bake)
        assert last["rays"] == alone["rays"] and [o["name"] for o in last["objects"]] == ["Floor", "Sphere"]
    finally:
        prt_addon.unregister()


@pytest.mark.slow
def test_jobs_bake_files_in_parallel_processes(blend_dir, tmp_path):
    """The parallel path itself (``run_parallel``), as ``--jobs`` takes it for large files."""
    out = tmp_path / "out"
    args = cli.parse_bake_args([str(blend_dir / "shadow.blend"), str(blend_dir / "second.blend"), "-o", str(out),
                                "--order", "2", "--samples", "4", "--jobs", "2"])
    files = cli.run_parallel(cli.plan_outputs(args), args, 2)
    assert [os.path.basename(f["output"]) for f in files] == ["shadow.blend", "second.blend"]
    for name in ("shadow.blend", "second.blend"):
        bakes, _ = read_bakes(out / name)
        assert set(bakes) == {"Floor", "Sphere"}


def test_jobs_on_small_files_bake_one_after_another(blend_dir, tmp_path):
    """Three small files: child processes would cost more than they overlap, so --jobs 2 is serial."""
    done = run(blend_dir / "shadow.blend", blend_dir / "second.blend", "-o", tmp_path / "out", "--jobs", "2",
               "--order", "2", "--samples", "4", "--json", tmp_path / "out" / "s.json")
    assert done.returncode == 0, done.stderr
    assert "--jobs 2: baking the 2 files one after another" in done.stderr
    summary = json.loads((tmp_path / "out" / "s.json").read_text())
    assert summary["jobs"] == 1 and len(summary["files"]) == 2


def test_choose_jobs_never_plans_worse_than_serial():
    small = [cli.FileWork(0.05, 10_000)] * 3
    assert cli.choose_jobs(2, small, cores=2)[0] == 1
    big = [cli.FileWork(2.0, 10_000)] * 4  # slow to open and save, few rays: overlap pays
    jobs, serial, parallel = cli.choose_jobs(2, big, cores=2)
    assert jobs == 2 and parallel < 0.9 * serial
    rays_only = [cli.FileWork(0.01, 10**9)] * 2  # the rays use every core in one process already
    assert cli.choose_jobs(4, rays_only, cores=2)[0] == 1
    assert cli.choose_jobs(8, big, cores=2)[0] == 4  # never more processes than files
    jobs, serial, parallel = cli.choose_jobs(1, big, cores=2)
    assert jobs == 1 and serial == parallel

# --------------------------------------------------------------------------- partial bakes


@pytest.fixture(scope="module")
def mixed_blend(tmp_path_factory):
    """A floor, a Suzanne with an Array modifier, two linked duplicates (Twin, Twin.R) and a
    ball excluded from the bake (``object.prt.exclude``, saved with the add-on registered)."""
    import bpy

    import prt_addon
    import scenes

    path = tmp_path_factory.mktemp("mixed") / "mixed.blend"
    scene = scenes.reset()
    prt_addon.register()
    try:
        scenes.zero_world(scene)
        scenes.add_grid(scene, "Floor", 4.0, 6)
        monkey = scenes.add_suzanne(scene, "Suzanne", (0.0, 0.0, 0.9), scale=0.5)
        monkey.modifiers.new("Array", "ARRAY")
        twin = scenes.add_sphere(scene, "Twin", 0.2, (-1.2, 0.8, 0.4), segments=8, rings=4)
        twin_r = bpy.data.objects.new("Twin.R", twin.data)
        scene.collection.objects.link(twin_r)
        scenes.add_sphere(scene, "Ball", 0.3, (1.2, 0.0, 0.5), segments=8, rings=4).prt.exclude = True
        scenes.add_point_light(scene, "Light", (0.3, -0.4, 3.0), 0.3, 500.0)
        bpy.ops.wm.save_as_mainfile(filepath=str(path))
    finally:
        prt_addon.unregister()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return path


def test_cli_bakes_what_it_can_lists_the_skipped_and_exits_0(mixed_blend, tmp_path):
    out, summary = tmp_path / "out", tmp_path / "s.json"
    done = run(mixed_blend, "-o", out, "--order", "2", "--samples", "4", "--json", summary)
    assert done.returncode == 0, done.stderr
    (entry,) = json.loads(summary.read_text())["files"]
    assert [o["name"] for o in entry["objects"]] == ["Floor"]  # Ball is excluded, the rest skipped
    reasons = {item["object"]: item["reason"] for item in entry["skipped"]}
    assert sorted(reasons) == ["Suzanne", "Twin", "Twin.R"]
    assert "the modifier 'Array' changes its topology" in reasons["Suzanne"]
    assert "shares its mesh 'Twin' with 'Twin.R'" in reasons["Twin"]
    for reason in reasons.values():
        assert f"mixed.blend: skipped: {reason}" in done.stderr  # told on stderr too, once each
        assert done.stderr.count(reason) == 1
    bakes, _scene = read_bakes(out / "mixed.blend")
    assert set(bakes) == {"Floor"}


@pytest.mark.slow
def test_cli_strict_refuses_a_file_with_an_object_it_cannot_bake_and_writes_nothing(mixed_blend, tmp_path):
    out, summary = tmp_path / "out", tmp_path / "s.json"
    before = digest(mixed_blend)
    done = run(mixed_blend, "-o", out, "--order", "2", "--samples", "4", "--json", summary, "--strict")
    assert done.returncode == 1
    line = error_line(done)
    assert "mixed.blend: --strict: 3 object(s) cannot be baked, so nothing is baked." in line
    assert "Object 'Suzanne': the modifier 'Array'" in line and "Object 'Twin.R' shares" in line
    assert not out.exists() and not summary.exists() and digest(mixed_blend) == before
    # Strict with only bakeable objects named bakes as usual.
    done = run(mixed_blend, "-o", out, "--order", "2", "--samples", "4", "--objects", "Floor", "--strict")
    assert done.returncode == 0, done.stderr


def test_cli_help_documents_strict():
    text = " ".join(cli.bake_parser().format_help().split())
    assert "--strict exit 1, baking nothing, when an object cannot be baked" in text


@pytest.mark.slow
def test_shards_and_their_merge_list_the_skipped_objects(mixed_blend, tmp_path):
    done = run(mixed_blend, "-o", tmp_path / "shards", "--shard", "0/1", "--order", "2", "--samples", "4",
               "--json", tmp_path / "0.json")
    assert done.returncode == 0, done.stderr
    (entry,) = json.loads((tmp_path / "0.json").read_text())["files"]
    assert [s["object"] for s in entry["skipped"]] == ["Suzanne", "Twin", "Twin.R"]
    assert isinstance(entry["skipped_receivers"], int)  # the receivers needing no rays, as before
    done = run("merge", tmp_path / "shards" / "mixed.shard-0-of-1.npz", "-o", tmp_path / "m.blend",
               "--json", tmp_path / "m.json")
    assert done.returncode == 0, done.stderr
    (merged,) = json.loads((tmp_path / "m.json").read_text())["files"]
    assert merged["skipped"] == entry["skipped"] and [o["name"] for o in merged["objects"]] == ["Floor"]
    bakes, _scene = read_bakes(tmp_path / "m.blend")
    assert set(bakes) == {"Floor"}


@pytest.mark.slow
def test_parallel_children_list_the_skipped_objects_without_telling_them_again(mixed_blend, tmp_path, capfd):
    """The parent tells each skipped object once, while checking; its --jobs children do not."""
    second = tmp_path / "second.blend"
    second.write_bytes(mixed_blend.read_bytes())
    args = cli.parse_bake_args([str(mixed_blend), str(second), "-o", str(tmp_path / "out"),
                                "--order", "2", "--samples", "4", "--jobs", "2"])
    capfd.readouterr()
    files = cli.run_parallel(cli.plan_outputs(args), args, 2)
    assert [[s["object"] for s in f["skipped"]] for f in files] == [["Suzanne", "Twin", "Twin.R"]] * 2
    assert "skipped:" not in capfd.readouterr().err
