"""The semantic map: a TSDF on Open3D's VoxelBlockGrid with per-voxel class (Dirichlet) and friction
(Normal-Gamma) beliefs, fused from RGB-D frames and corrected by touch probes (seed paper section III-A).

The data flow, one module a stage: ``pipeline.map_sequence`` feeds a recording's frames (``scenes``) and
their class evidence (``segmentation``) into a ``SemanticMap`` (``grid``; ``integrate``, ``tracking``), which
``probe``, ``query`` and ``mesh`` read and correct; ``outputs.write_outputs`` writes a run's files, ``store``
saves and loads maps (``checkpoint`` for runs in progress), ``ply`` meshes with per-vertex semantics and
``render`` pictures.
"""
from fusion.grid import SemanticMap
from fusion.integrate import FrameStats
from fusion.mesh import SemanticMesh
from fusion.outputs import write_outputs
from fusion.pipeline import MapRun, map_sequence
from fusion.ply import read_ply, write_ply
from fusion.probe import ProbeResult
from fusion.query import QueryResult
from fusion.settings import MapSettings
from fusion.store import load_map, save_map

__all__ = ["FrameStats", "MapRun", "MapSettings", "ProbeResult", "QueryResult", "SemanticMap", "SemanticMesh",
           "load_map", "map_sequence", "read_ply", "save_map", "write_outputs", "write_ply"]
