import subprocess
import sys


def test_rift_env_imports_neither_torch_nor_rift_agents():
    code = (
        "import sys, gymnasium, rift_env\n"
        "env = gymnasium.make('RIFT-Intersection-v0')\n"
        "env.reset(seed=0)\n"
        "penv = rift_env.parallel_env()\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'rift_agents'))\n"
        "print(bad)\n"
        "sys.exit(1 if bad else 0)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
