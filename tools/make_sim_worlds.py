"""Write the simulated worlds as DXF files: ``maps/sim-clean.dxf`` and ``maps/sim-cluttered.dxf``.

Deterministic: running it again gives the same bytes. Layers: ``WALLS`` (the map, LINE start -> end
is the vector's direction, free space on its left), ``OBSTACLES`` (objects absent from the map),
``PATH`` (the robot's path as a polyline). Units: metres.

    python tools/make_sim_worlds.py [--out-dir maps]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from vecloc.sim.worlds import clean_world, cluttered_world, save_world_dxf


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out-dir", type=Path, default=Path(__file__).resolve().parent.parent / "maps")
    args = ap.parse_args(argv)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    for world in (clean_world(), cluttered_world()):
        path = args.out_dir / f"sim-{world.name}.dxf"
        save_world_dxf(world, path)
        print(f"{path}: {len(world.map)} map vectors, {len(world.obstacles_xy)} obstacle segments")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
