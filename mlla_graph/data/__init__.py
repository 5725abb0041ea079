"""Run data: the on-disk format and its readers/writers."""

from mlla_graph.data.dataset import Dataset, load_dataset, write_dataset

__all__ = ["Dataset", "load_dataset", "write_dataset"]
