"""Helpers for tests that run a real simulated cell over loopback Zenoh."""

from __future__ import annotations

from dataclasses import replace

from robot_bridge.cell_config import CellConfig
from robot_bridge.network.zenoh_session import free_loopback_port as free_port


def fast_cell(**zenoh: object) -> CellConfig:
    """The default cell on a fresh loopback port, with fast joint moves so that tests are short."""
    cell = CellConfig.load().with_zenoh(router_endpoint=f"tcp/127.0.0.1:{free_port()}", **zenoh)
    return replace(cell, joint_speed=6.0, reply_margin_s=1.0)
