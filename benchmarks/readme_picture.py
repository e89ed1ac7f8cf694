"""The README's picture, from a demo run: ``python benchmarks/readme_picture.py out/demo [-o docs/images/demo_transfer.png]``.

Loads the demo's ``spot_to_deformed.pair.npz``, bakes the target's texture into spot's own UVs
(:func:`neuralatlas.export.bake_texture_transfer`) and renders it beside the old per-vertex lookup
and the target (:func:`neuralatlas.viz.transfer.render_texture_transfer`).
"""
from __future__ import annotations

import argparse
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("demo", help="the output folder of `neuralatlas demo`")
    ap.add_argument("-o", "--output", default=str(Path(__file__).resolve().parents[1] / "docs/images/demo_transfer.png"))
    args = ap.parse_args()
    from neuralatlas.export import bake_texture_transfer
    from neuralatlas.maps.pair import SurfacePair
    from neuralatlas.viz.transfer import render_texture_transfer

    pair = SurfacePair.load(Path(args.demo) / "spot_to_deformed.pair.npz")
    baked = bake_texture_transfer(pair, size=1024)
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    print(render_texture_transfer(pair, baked, args.output, size=(1500, 520)))


if __name__ == "__main__":
    main()
