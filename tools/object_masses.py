"""Print each grab-myodm object's mass as MuJoCo computes it from its collision hulls.

Example::

    .venv/bin/python tools/object_masses.py                       # the objects of all tasks
    .venv/bin/python tools/object_masses.py mug_drink3 duck_lift  # the objects of these tasks
    .venv/bin/python tools/object_masses.py --shipped-only        # skip the coacd decomposition

A scene's object gets its mass and inertia from its collision hulls at ``object.density``
(``pkda_datagen.scene``).  For every object this prints the mass of the solid visual mesh (its
volume times the density, the reference), the mass MuJoCo gives it with MyoDM's shipped
``contact*.stl`` hulls (``object.hulls: auto``) and with coacd's hulls of the visual mesh (the
default ``object.hulls: coacd``; decomposed and cached on first use, about 15 s per object), each
with its ratio to the solid's.  Hulls that overlap count their shared volume twice, so a ratio
well above 1 means the simulated object is that much heavier than the mesh it shows.
"""

from __future__ import annotations

import argparse
import statistics

import trimesh

from pkda_datagen.objects import ObjectSettings, object_geometry
from pkda_datagen.scene import object_mass_kg
from pkda_datagen.sources import grab_myodm
from pkda_datagen.sources.myodm_data import ensure_myodm_data


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("tasks", nargs="*", help="task names (default: all available)")
    parser.add_argument("--shipped-only", action="store_true", help="do not run coacd")
    args = parser.parse_args(argv)

    settings = ObjectSettings()
    shipped_settings = settings.model_copy(update={"hulls": "auto"})
    root = ensure_myodm_data()
    objects = sorted(
        {grab_myodm.object_name_of(t) for t in args.tasks or grab_myodm.available_tasks()}
    )
    print(f"density {settings.density:g} kg/m^3, coacd threshold {settings.coacd_threshold:g}")
    print(
        f"{'object':16s} {'solid kg':>9s} {'shipped':>8s} {'kg':>7s} {'ratio':>6s} {'coacd':>6s} {'kg':>7s} {'ratio':>6s}"
    )
    shipped_ratios: list[float] = []
    coacd_ratios: list[float] = []
    for name in objects:
        visual, shipped = grab_myodm.object_files(root, name)
        mesh = trimesh.load(visual, force="mesh")
        solid_kg = float(mesh.volume) * settings.density
        line = f"{name:16s} {solid_kg:9.3f}{'' if mesh.is_watertight else '*'}"
        if shipped:
            hulls = object_geometry(visual, [str(h) for h in shipped], shipped_settings)
            kg = object_mass_kg(hulls, shipped_settings)
            shipped_ratios.append(kg / solid_kg)
            line += f" {len(shipped):8d} {kg:7.3f} {kg / solid_kg:6.2f}"
        else:
            line += f" {'-':>8s} {'-':>7s} {'-':>6s}"
        if not args.shipped_only:
            hulls = object_geometry(visual, [], settings)
            kg = object_mass_kg(hulls, settings)
            coacd_ratios.append(kg / solid_kg)
            line += f" {len(hulls.collision_meshes):6d} {kg:7.3f} {kg / solid_kg:6.2f}"
        print(line, flush=True)
    print(
        "* the visual mesh is not watertight: its volume, and so the solid's mass, is approximate"
    )
    for label, ratios in (("shipped", shipped_ratios), ("coacd", coacd_ratios)):
        if ratios:
            over = sum(r > 1.5 for r in ratios)
            print(
                f"{label}: median ratio {statistics.median(ratios):.2f}, max {max(ratios):.2f}, "
                f"{over} of {len(ratios)} objects over 1.5x the solid's mass"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
