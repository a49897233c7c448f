"""Stage 1: the catalogs as Parquet tables (catalog/objects, furniture, surfaces)."""

from __future__ import annotations

import pyarrow as pa

from apor.inputs import Catalog


def catalog_tables(catalog: Catalog) -> dict[str, pa.Table]:
    """Flat, join-free tables of the catalog; keys are file stems under catalog/."""
    objects = pa.Table.from_pylist(
        [{"object_id": o.object_id, **o.model_dump(mode="json")} for o in catalog.objects],
        schema=pa.schema(
            [
                ("object_id", pa.string()),
                ("name", pa.string()),
                ("category", pa.string()),
                ("color", pa.string()),
                ("rooms", pa.list_(pa.string())),
                ("profiles", pa.list_(pa.string())),
                ("source", pa.string()),
                ("ithor_type", pa.string()),
                ("provenance", pa.string()),
            ]
        ),
    )
    furniture = pa.Table.from_pylist(
        [
            {
                "furniture_id": p.furniture_id,
                "type": p.type,
                "variant": p.variant,
                "description": p.description,
                "surface_ids": p.surface_ids(),
                "rooms": sorted(r for r, rule in catalog.rooms.items() if p.type in rule.allowed),
            }
            for p in catalog.furniture
        ],
        schema=pa.schema(
            [
                ("furniture_id", pa.string()),
                ("type", pa.string()),
                ("variant", pa.string()),
                ("description", pa.string()),
                ("surface_ids", pa.list_(pa.string())),
                ("rooms", pa.list_(pa.string())),
            ]
        ),
    )
    surfaces = pa.Table.from_pylist(
        [
            {"surface_id": f"{p.furniture_id}.{s.name}", "furniture_id": p.furniture_id, **s.model_dump(mode="json")}
            for p in catalog.furniture
            for s in p.surfaces
        ],
        schema=pa.schema(
            [
                ("surface_id", pa.string()),
                ("furniture_id", pa.string()),
                ("name", pa.string()),
                ("kind", pa.string()),
                ("level", pa.string()),
                ("enclosed", pa.bool_()),
            ]
        ),
    )
    return {"objects": objects, "furniture": furniture, "surfaces": surfaces}
