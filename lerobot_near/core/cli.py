"""Shared entry-point plumbing: parse a draccus config the LeRobot way, and report known input/output
problems as one line (the messages already name the problem and the fix) instead of a traceback."""

import logging
import sys
from collections.abc import Callable

from lerobot_near.core.errors import CheckpointError, ConfigError, DatasetFormatError

# FileNotFoundError covers DatasetNotFoundError; FileExistsError covers OutputExistsError and
# OutputLockedError.
EXPECTED_ERRORS = (DatasetFormatError, FileNotFoundError, FileExistsError, CheckpointError, ConfigError)


def run_cli(config_class: type, fn: Callable) -> None:
    from draccus.utils import ParsingError
    from lerobot.configs import parser

    def _main(cfg):
        return fn(cfg)

    _main.__annotations__ = {"cfg": config_class}  # parser.wrap reads the config class from here
    logging.basicConfig(level=logging.INFO)
    try:
        parser.wrap()(_main)()
    except ParsingError as e:  # e.g. a __post_init__ check on the flags; its cause is the useful part
        print(f"error: {e.__cause__ or e}", file=sys.stderr)
        sys.exit(2)
    except EXPECTED_ERRORS as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(1)
