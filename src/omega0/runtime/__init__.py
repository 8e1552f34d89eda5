"""Deployment runtime: receding-horizon execution, safety, controllers, policy server/client."""

from omega0.runtime.executor import (
    EXECUTOR_PRESETS,
    AsyncExecutor,
    ExecutorConfig,
    RecedingHorizonExecutor,
    check_async_timing,
    get_executor_config,
)
from omega0.runtime.safety import CommandGuard, SafetyConfig, SafetyStop

__all__ = [
    "EXECUTOR_PRESETS",
    "AsyncExecutor",
    "CommandGuard",
    "ExecutorConfig",
    "RecedingHorizonExecutor",
    "SafetyConfig",
    "SafetyStop",
    "check_async_timing",
    "get_executor_config",
]
