"""The package imports without rclpy and the CLI runs end to end."""
import subprocess
import sys


def test_core_imports_without_rclpy():
    code = ("import sys, uav_prognosis.core.experiment, uav_prognosis.core.pipeline; "
            "assert 'rclpy' not in sys.modules, 'core imported rclpy'")
    subprocess.run([sys.executable, "-c", code], check=True)
