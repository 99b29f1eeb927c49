"""Pattern databases built from the navigation catalogue for the star identifiers."""

from catalog.patterns.lpt import (
    AngularDatabase,
    NeighbourTable,
    RadialDatabase,
    build_angular_database,
    build_neighbour_table,
    build_radial_database,
    catalog_digest,
    tangent_basis,
)

__all__ = [
    "AngularDatabase",
    "NeighbourTable",
    "RadialDatabase",
    "build_angular_database",
    "build_neighbour_table",
    "build_radial_database",
    "catalog_digest",
    "tangent_basis",
]
