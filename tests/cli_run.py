"""The installed console script's code path, in a fresh interpreter: one helper for the CLI tests."""
import subprocess
import sys

CLI = "import sys; from gotrack_cv.app.cli import main; sys.exit(main())"


def run_cli(*argv, cwd=None, env=None, timeout=120):
    """Run ``gotrack-cv ARGV...`` as a user would; returns the CompletedProcess (text output)."""
    return subprocess.run([sys.executable, "-c", CLI, *map(str, argv)], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd, env=env)
