"""The console entry point's process settings (read before torch loads the OpenMP runtime)."""

from __future__ import annotations

import os
import subprocess
import sys

from stereo_lightning.entry import INFERENCE_COMMANDS, process_settings


def test_inference_commands_get_the_passive_wait_policy_and_training_does_not() -> None:
    for command in INFERENCE_COMMANDS:
        assert process_settings([command, "--config", "c.yaml"]) == {"OMP_WAIT_POLICY": "PASSIVE"}
        assert process_settings(["--verbose", command]) == {"OMP_WAIT_POLICY": "PASSIVE"}  # flags may come first
    for argv in (["fit", "--config", "c.yaml"], ["score"], ["quickstart"], [], ["--help"]):
        assert process_settings(argv) == {}


def _policy_seen_by_a_command(command: str, **env: str) -> str:
    """``OMP_WAIT_POLICY`` inside ``python -m stereo_lightning <command>`` (the tool's code is replaced by a probe)."""
    probe = ("import os, sys, runpy, types\n"
             "cli = types.ModuleType('stereo_lightning.cli')  # a stand-in: the real one imports torch\n"
             "cli.main = lambda: print(os.environ.get('OMP_WAIT_POLICY', '<unset>'), 'torch' in sys.modules)\n"
             "sys.modules['stereo_lightning.cli'] = cli\n"
             f"sys.argv = ['stereo-lightning', {command!r}]\n"
             "runpy.run_module('stereo_lightning', run_name='__main__')\n")
    clean = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    out = subprocess.run([sys.executable, "-c", probe], env={**clean, **env}, capture_output=True, text=True,
                         check=True, timeout=300)
    policy, torch_loaded = out.stdout.split()
    assert torch_loaded == "False"  # the settings are made before torch (and its OpenMP runtime) loads
    return policy


def test_the_module_entry_point_applies_them_unless_set() -> None:
    assert _policy_seen_by_a_command("predict") == "PASSIVE"
    assert _policy_seen_by_a_command("fit") == "<unset>"
    assert _policy_seen_by_a_command("predict", OMP_WAIT_POLICY="ACTIVE") == "ACTIVE"
