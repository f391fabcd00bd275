"""The benchmark's dataset names, the OGBench env and dataset type each means, and the published numbers.

cube-single's datasets keep their short names (``play``, ``noisy``: every committed cube-single row uses
them); the rest of OGBench's manipulation suite is named as OGBench names it, without the version
(``cube-double-play``, ``scene-noisy``, ``puzzle-3x3-play``).
"""

from __future__ import annotations

CUBE_SINGLE = ("play", "noisy")
SUITE = (
    "cube-double-play",
    "scene-play",
    "puzzle-3x3-play",
    "cube-double-noisy",
    "scene-noisy",
    "puzzle-3x3-noisy",
)
DATASETS = CUBE_SINGLE + SUITE
DATASET_TYPES = ("play", "noisy")

# Success (%) on the standard goal-conditioned protocol (5 tasks x 50 episodes), from the papers: OGBench's
# GCIQL (arXiv:2410.20092, Table 2: 1M steps x 1024 on a GPU, 8 seeds) and the strongest number known for the
# dataset, with its method (that method's paper).
SUITE_REFERENCES = {
    "cube-double-play": {
        "gciql_ogbench": "40 ± 5",
        "best": "60 ± 4",
        "best_method": "GCIVL + dual goal repr.",
    },
    "scene-play": {"gciql_ogbench": "51 ± 4", "best": "90", "best_method": "CTA"},
    "puzzle-3x3-play": {"gciql_ogbench": "95 ± 1", "best": "95 ± 1", "best_method": "GCIQL (OGBench)"},
    "cube-double-noisy": {"gciql_ogbench": "23 ± 3", "best": "54 ± 5", "best_method": "CoGHP"},
    "scene-noisy": {"gciql_ogbench": "26 ± 2", "best": "30 ± 3", "best_method": "CRL + action chunking"},
    "puzzle-3x3-noisy": {"gciql_ogbench": "94 ± 3", "best": "94 ± 3", "best_method": "GCIQL (OGBench)"},
}


def split_dataset(name: str) -> tuple[str, str]:
    """``play`` -> (``cube-single``, ``play``); ``scene-noisy`` -> (``scene``, ``noisy``)."""
    if name in CUBE_SINGLE:
        return "cube-single", name
    env, _, dataset_type = name.rpartition("-")
    if name not in SUITE or dataset_type not in DATASET_TYPES:
        raise ValueError(f"unknown benchmark dataset {name!r}; the datasets are {', '.join(DATASETS)}")
    return env, dataset_type


def env_id(name: str) -> str:
    """The OGBench env a dataset is evaluated on (``scene-play`` -> ``scene-v0``)."""
    return f"{split_dataset(name)[0]}-v0"


def config_name(method: str, name: str) -> str:
    """``configs/<this>.json``: ``near_cube_single_play``, ``gciql_puzzle_3x3_noisy``."""
    env, dataset_type = split_dataset(name)
    return f"{method}_{env.replace('-', '_')}_{dataset_type}"


def dataset_order(name: str) -> int:
    return DATASETS.index(name) if name in DATASETS else len(DATASETS)
