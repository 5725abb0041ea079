"""Recorded data into the run format (docs/recorded-data.md): ROS 1 / ROS 2 bags
(``bag.py``, through rosbags) and EuRoC MAV folders (``euroc.py``); ``common.py`` holds the
import summary and the writer of the run with its ``origin.yaml``."""

from mlla_graph.data.importers.bag import BagOptions, BagTopics, read_bag
from mlla_graph.data.importers.common import Imported, write_imported
from mlla_graph.data.importers.euroc import read_euroc

__all__ = ["BagOptions", "BagTopics", "Imported", "read_bag", "read_euroc", "write_imported"]
