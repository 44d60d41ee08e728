"""Where frames come from: synthetic scenes with ground truth, and sequence folders on disk.

The in-memory API: ``Frame``, ``Sequence``, ``Intrinsics``; ``make_scene`` and ``training_frames`` render
synthetic sequences; ``write_sequence`` / ``read_sequence`` write and read the canonical folder
(``write_sequence_folder`` renders and replaces a whole folder at once);
``read_any`` reads any supported folder (canonical, TUM, Redwood, ScanNet, 7-Scenes / 3DMatch;
``detect_format`` says which), ``write_tum`` and ``write_sevenscenes`` write a TUM and a 7-Scenes folder,
``read_report`` lists what a reader left out, ``has_poses`` says whether the poses are known, and
``FrameError`` is the ``InputError`` of a frame that cannot be used (undecodable, or known bad: skippable).
"""
from scenes.open3d_import import defer_plotly_helpers

defer_plotly_helpers()  # before anything imports Open3D (scenes.open3d_import)

from scenes.camera import Intrinsics  # noqa: E402
from scenes.formats.canonical import read_sequence, write_sequence, write_sequence_folder  # noqa: E402
from scenes.formats.detect import detect_format, has_poses, read_any, read_report  # noqa: E402
from scenes.formats.files import FrameError  # noqa: E402
from scenes.formats.sevenscenes import write_sevenscenes  # noqa: E402
from scenes.formats.tum import write_tum  # noqa: E402
from scenes.sequence import Frame, LazyFrames, Sequence  # noqa: E402
from scenes.synthetic.layouts import NAMED_SCENES, random_scene  # noqa: E402
from scenes.synthetic.make import make_scene, training_frames  # noqa: E402

__all__ = ["Frame", "FrameError", "Intrinsics", "LazyFrames", "NAMED_SCENES", "Sequence", "detect_format",
           "has_poses", "make_scene", "random_scene", "read_any", "read_report", "read_sequence",
           "training_frames", "write_sequence", "write_sequence_folder", "write_sevenscenes", "write_tum"]
