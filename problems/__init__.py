"""Worlds and benchmark cases (installed as ``aippms_opt.problems``).

The Rover Exploration world of docs/method.md §1: seeded maps (:func:`generate_map`, a GP family,
the Jacksboro terrain), fields from data (:class:`Field`, :func:`load_field`), obstacles
(:class:`Disc`, :class:`Polygon`), settings (:class:`RoverProblem`), the planner's view
(:class:`WorldFacts`), the true world (:class:`RoverWorld`), the grid action model
(:class:`GridModel`) and the 9 benchmark cases.
"""

from .cases import (
    BENCHMARK_CASES,
    BUDGETS,
    FAMILIES,
    SIGMAS,
    TRIALS,
    UNKNOWN_CASES,
    BenchmarkCase,
    FamilyCase,
    case_names,
    family_cases,
    get_case,
    parse_case,
)
from .fields import (
    UNIT_BOUNDS,
    Field,
    check_bounds,
    domain_points,
    domain_scale,
    field_from_array,
    grid_indices,
    jacksboro_field,
    jacksboro_window,
    load_field,
)
from .grid import GRID_ACTIONS, MOVES, GridModel
from .maps import (
    MAP_FAMILIES,
    generate_gp_map,
    generate_map,
    gp_sample,
    lattice_points,
    nearest_cells,
)
from .obstacles import (
    Disc,
    Polygon,
    first_crossing,
    obstacle_from_dict,
    path_length,
    shortest_path,
)
from .rover import (
    START_BASE,
    START_JITTER_STD,
    RoverProblem,
    RoverWorld,
    WorldFacts,
    jittered_start,
)
from .seeding import STREAMS, stream_rng, stream_seed
from .sensors import DRILL, DRILL_NOISE_VAR, SENSOR_NAMES, SPECTROMETER, Sensor

__all__ = [
    "UNIT_BOUNDS",
    "Disc",
    "Field",
    "Polygon",
    "check_bounds",
    "domain_points",
    "domain_scale",
    "field_from_array",
    "first_crossing",
    "grid_indices",
    "jacksboro_field",
    "jacksboro_window",
    "load_field",
    "obstacle_from_dict",
    "path_length",
    "shortest_path",
    "BENCHMARK_CASES",
    "BUDGETS",
    "DRILL",
    "DRILL_NOISE_VAR",
    "GRID_ACTIONS",
    "MAP_FAMILIES",
    "MOVES",
    "SENSOR_NAMES",
    "SIGMAS",
    "SPECTROMETER",
    "START_BASE",
    "START_JITTER_STD",
    "STREAMS",
    "TRIALS",
    "BenchmarkCase",
    "FamilyCase",
    "FAMILIES",
    "UNKNOWN_CASES",
    "family_cases",
    "GridModel",
    "RoverProblem",
    "RoverWorld",
    "Sensor",
    "WorldFacts",
    "case_names",
    "generate_gp_map",
    "generate_map",
    "get_case",
    "gp_sample",
    "jittered_start",
    "lattice_points",
    "nearest_cells",
    "parse_case",
    "stream_rng",
    "stream_seed",
]
