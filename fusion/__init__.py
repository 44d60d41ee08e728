"""The semantic map: a TSDF on Open3D's VoxelBlockGrid with per-voxel class (Dirichlet) and friction
(Normal-Gamma) beliefs, fused from RGB-D frames and corrected by touch probes (seed paper section III-A).

The data flow, one module a stage: ``pipeline.map_sequence`` feeds a recording's frames (``scenes``) and
their class evidence (``segmentation``) into a ``SemanticMap`` (``grid``; ``integrate``, ``tracking``), which
``probe``, ``query`` and ``mesh`` read and correct; ``outputs.write_outputs`` writes a run's files, ``store``
saves and loads maps (``checkpoint`` for runs in progress), ``ply`` meshes with per-vertex semantics and
``render`` pictures.
"""
from scenes.open3d_import import defer_plotly_helpers

defer_plotly_helpers()  # before fusion.grid imports Open3D (scenes.open3d_import)

from fusion.grid import SemanticMap  # noqa: E402
from fusion.integrate import FrameStats  # noqa: E402
from fusion.mesh import SemanticMesh  # noqa: E402
from fusion.outputs import write_outputs  # noqa: E402
from fusion.pipeline import MapRun, map_sequence  # noqa: E402
from fusion.ply import read_ply, write_ply  # noqa: E402
from fusion.probe import ProbeResult  # noqa: E402
from fusion.query import QueryResult  # noqa: E402
from fusion.settings import MapSettings  # noqa: E402
from fusion.store import load_map, save_map  # noqa: E402

__all__ = ["FrameStats", "MapRun", "MapSettings", "ProbeResult", "QueryResult", "SemanticMap", "SemanticMesh",
           "load_map", "map_sequence", "read_ply", "save_map", "write_outputs", "write_ply"]
