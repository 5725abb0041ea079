"""mlla_graph: drift-free lunar rover navigation by maximum-likelihood aerial-to-ground
landmark matching (MLLA), fused in an error-state EKF and a GTSAM factor graph."""

import logging
import os

__version__ = "0.1.0"

logging.getLogger(__name__).addHandler(logging.NullHandler())


class MllaError(Exception):
    """Base class of every error caused by bad input (config, catalog, run data).

    The message names the file, line and field and says what was expected; the CLI
    prints it as one line and exits with status 2.
    """


class ConfigError(MllaError):
    """A configuration file or value is invalid."""


class DataError(MllaError):
    """A catalog, dataset or trajectory file is malformed."""


def data_error(path, message: str, line: int | None = None, field: str | None = None) -> DataError:
    """Build a DataError whose message reads `path:line: field: message`."""
    where = str(path) if line is None else f"{path}:{line}"
    what = message if field is None else f"field '{field}': {message}"
    return DataError(f"{where}: {what}")


def one_blas_thread() -> None:
    """Ask numpy's BLAS for one thread unless the environment already chose (effective
    only before numpy is first imported: the CLI, the scripts and the tests call it first).

    The estimators multiply matrices of at most a few hundred rows, where BLAS threads
    cost more than they bring: on the 2-core test machine under load the EKF took 5.9 s
    with one thread and 15-54 s with the default two."""
    for var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
