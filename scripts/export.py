"""Export baked PRT objects of a .blend to glTF 2.0 binary (.glb), for engines (docs/export.md).

With the ``bpy`` module::

    python scripts/export.py IN.blend -o OUT.glb [--objects NAME ...] [--atlas float32|float16]

Inside Blender (options after ``--``; the file Blender opened is exported)::

    blender -b IN.blend -P scripts/export.py -- -o OUT.glb [--objects NAME ...]

Without ``--objects`` every visible baked mesh is exported, with the scene's lights. A named
object that is not a mesh or has no bake, an unwritable output or a bad input file exits
non-zero with one line on stderr and writes nothing; a stale bake is a warning. The .glb is
written to a temporary file beside ``OUT.glb`` and moved into place.
"""

from __future__ import annotations

import argparse
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
if HERE not in sys.path:
    sys.path.insert(0, HERE)

import bake as bake_cli  # noqa: E402  (the batch CLI: its input checks and add-on loading)


def parser() -> argparse.ArgumentParser:
    p = bake_cli._Parser(prog="export.py", description="Export baked PRT objects to a .glb.")
    p.add_argument("input", nargs="?", help="the .blend file (inside Blender: the file it opened)")
    p.add_argument("-o", "--output", required=True, help="the .glb file to write")
    p.add_argument("--objects", nargs="+", metavar="NAME", help="baked mesh objects to export (default: all)")
    p.add_argument("--atlas", choices=("float32", "float16"), default="float32",
                   help="texture bakes' atlas precision (float32: exact; float16: half the bytes)")
    return p


def main(argv=None) -> int:
    try:
        import bpy

        in_blender = bake_cli.inside_blender()
        options, opened = bake_cli.split_invocation(sys.argv if argv is None else argv, inside_blender=in_blender,
                                                    opened_file=bpy.data.filepath if in_blender else "")
        args = parser().parse_args(options)
        source = args.input or opened
        if not source:
            raise bake_cli.CLIError("no input .blend file given", 2)
        source = bake_cli.check_blend(source)
        output = os.path.abspath(args.output)
        if not output.lower().endswith(".glb"):
            raise bake_cli.CLIError(f"output '{args.output}' must end in .glb", 2)
        addon = bake_cli.load_addon()
        if source != os.path.abspath(bpy.data.filepath or ""):
            bake_cli.open_blend(source)
        export_gltf = __import__(addon.__name__ + ".blender.export_gltf", fromlist=["export_gltf"])
        bpy.context.view_layer.update()
        try:
            report = export_gltf.export_glb(bpy.context.scene, output, args.objects, args.atlas)
        except export_gltf.ExportError as exc:
            raise bake_cli.CLIError(f"{os.path.basename(source)}: {exc}") from None
        for warning in report.warnings:
            print(f"export.py: warning: {warning}", file=sys.stderr)
        print(f"exported {', '.join(report.objects)} and {len(report.lights)} light(s) → {report.path}",
              file=sys.stderr)
        return 0
    except bake_cli.CLIError as exc:
        print(f"export.py: error: {exc}", file=sys.stderr)
        return exc.code


if __name__ == "__main__":
    code = main()
    sys.path.insert(0, os.path.dirname(HERE))
    from prt_addon.blender import compat

    if code or compat.exit_crashes():
        compat.exit_process(code)
