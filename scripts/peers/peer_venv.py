"""The peer scripts' shared bootstrap: import what a script needs, or else make a venv
($LFC_PEERS_VENV, default target/peers-venv beside the repository root), install the missing
packages there from PyPI and re-run the script with that interpreter."""

import os
import subprocess
import sys

REPO = os.path.abspath(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))


def ensure(modules, requirements, tag):
    """Returns when every module of `modules` imports; otherwise installs `requirements` into
    the venv and re-executes the calling script there (at most once: `tag` names the marker
    in the environment and the log lines)."""
    probe = "import " + ", ".join(modules)
    try:
        exec(probe, {})
        return
    except ImportError:
        pass
    marker = f"LFC_PEERS_REEXEC_{tag.upper().replace('-', '_')}"
    if os.environ.get(marker):
        sys.exit(f"{', '.join(modules)} still missing inside the venv; giving up")
    venv = os.environ.get("LFC_PEERS_VENV", os.path.join(REPO, "target", "peers-venv"))
    py = os.path.join(venv, "bin", "python")
    if not os.path.exists(py):
        print(f"[{tag}] creating venv {venv}", file=sys.stderr)
        subprocess.check_call([sys.executable, "-m", "venv", venv])
    if subprocess.run([py, "-c", probe], capture_output=True).returncode != 0:
        print(f"[{tag}] installing {' '.join(requirements)} from PyPI", file=sys.stderr)
        subprocess.check_call([py, "-m", "pip", "install", "-q", *requirements])
    script = os.path.abspath(sys.argv[0])
    os.execve(py, [py, script] + sys.argv[1:], dict(os.environ, **{marker: "1"}))
