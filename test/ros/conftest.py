"""Fixtures for ROS tests: a ROS_DOMAIN_ID no other process on this machine uses, loopback-only
discovery, an rclpy context per test, and the environment for node processes.

Every ROS test takes `ros_domain` (directly or through `ros_context` / `ros_env`), so parallel
test runs (and other helpers' runs on the same machine) never see each other's nodes.
"""

from __future__ import annotations

import importlib.util
import os

import pytest

from marsupial_deploy_ros.demo import reserved_domain_id
from marsupial_deploy_ros.demo import ros_env as _ros_env

HAVE_ROS = all(importlib.util.find_spec(m) is not None for m in ("rclpy", "marsupial_deploy_msgs"))
if not HAVE_ROS:  # `make test` builds both; a bare checkout without them skips this directory
    collect_ignore_glob = ["test_*.py"]

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"


@pytest.fixture
def ros_domain(monkeypatch: pytest.MonkeyPatch):
    """A reserved ROS_DOMAIN_ID (flock'd for the test), exported with LOCALHOST discovery."""
    with reserved_domain_id() as domain:
        monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
        monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        yield domain


@pytest.fixture
def ros_context(ros_domain: int):
    """An initialised rclpy Context on the test's domain; shut down afterwards."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context, domain_id=ros_domain)
    try:
        yield context
    finally:
        context.try_shutdown()


@pytest.fixture
def ros_env(ros_domain: int) -> dict[str, str]:
    """Environment for node processes started by a test (same domain, loopback discovery)."""
    return _ros_env(ros_domain)


@pytest.fixture(scope="module")
def module_ros_env():
    """Environment for node processes shared by one module's tests (a domain reserved for the module)."""
    with reserved_domain_id() as domain:
        yield _ros_env(domain)
