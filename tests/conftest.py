"""Shared fixtures: small synthetic sequences rendered or written once per test session."""
from dataclasses import replace
from pathlib import Path

import pytest

from scenes import make_scene, write_sequence


@pytest.fixture(scope="session")
def cone_clean(tmp_path_factory) -> Path:
    """The cone scene, noise off, 20 frames at 320x240, as a canonical folder."""
    folder = tmp_path_factory.mktemp("cone_clean")
    write_sequence(make_scene("cone", noise=False, frames=20, width=320, height=240), folder)
    return folder


@pytest.fixture(scope="session")
def cone_small(tmp_path_factory) -> Path:
    """The cone scene with noise, 12 frames at 160x120 (for fast end-to-end and failure tests)."""
    folder = tmp_path_factory.mktemp("cone_small")
    write_sequence(make_scene("cone", noise=True, frames=12, width=160, height=120), folder)
    return folder


@pytest.fixture(scope="session")
def room_walk():
    """The room scene's walk, noise off, 60 frames at 320x240, rendered once and held in memory (60 MB)."""
    seq = make_scene("room", noise=False, frames=60, width=320, height=240)
    return replace(seq, frames=list(seq.frames))
