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
from catalog.patterns.pairs import (
    PAIR_DB_VERSION,
    PairDatabase,
    build_pair_database,
    load_pair_database,
)
from catalog.patterns.quads import QUAD_DB_VERSION, QuadDatabase, build_quad_database, load_quad_database
from catalog.patterns.triangle import TrianglePairs, build_triangle_pairs

__all__ = [
    "PAIR_DB_VERSION",
    "QUAD_DB_VERSION",
    "QuadDatabase",
    "build_quad_database",
    "load_quad_database",
    "AngularDatabase",
    "PairDatabase",
    "build_pair_database",
    "load_pair_database",
    "NeighbourTable",
    "RadialDatabase",
    "TrianglePairs",
    "build_angular_database",
    "build_neighbour_table",
    "build_triangle_pairs",
    "build_radial_database",
    "catalog_digest",
    "tangent_basis",
]
