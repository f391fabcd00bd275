"""OGBench manipulation data (cube-single/double/triple, scene, puzzle) as LeRobotDatasets.

Two ways in, one path into LeRobot: ``collect`` regenerates the official ``.npz`` files with OGBench's
oracles (``lerobot-near-collect``), ``convert`` turns an official or collected ``.npz`` into a
LeRobotDataset v3.0 (``lerobot-near-convert``), and ``npz_format`` defines and validates the layout both
share. The val split is always its own dataset: ``<root>-val`` / ``<repo_id>-val``.

Heavy imports (MuJoCo, LeRobot) happen inside the functions, so importing this package is cheap.
"""

from lerobot_near.core.atomic import OutputExistsError
from lerobot_near.datasets.collect import CollectConfig, collect_dataset
from lerobot_near.datasets.convert import (
    ConvertConfig,
    DatasetNotFoundError,
    convert_dataset,
    convert_npz_to_lerobot,
    resolve_dataset_name,
)
from lerobot_near.datasets.npz_format import (
    ACTION_NAMES,
    DatasetFormatError,
    NpzLayout,
    load_npz,
    save_npz,
    validate_arrays,
)

__all__ = [
    "ACTION_NAMES",
    "CollectConfig",
    "ConvertConfig",
    "DatasetFormatError",
    "DatasetNotFoundError",
    "NpzLayout",
    "OutputExistsError",
    "collect_dataset",
    "convert_dataset",
    "convert_npz_to_lerobot",
    "load_npz",
    "resolve_dataset_name",
    "save_npz",
    "validate_arrays",
]
