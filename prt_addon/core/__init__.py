"""Pure numpy core of PRT for Blender: SH maths, sampling, transfer, lights, shading.

Nothing under ``core`` imports ``bpy``; it is usable and testable without Blender.
"""
