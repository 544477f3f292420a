"""Run ``gotrack-cv ARGV...`` for the CLI tests: in this process (``run_cli``, the default: no new
interpreter, the session's meshes and caches stay warm) or in a fresh interpreter as a user would
(``run_cli_process``, kept for what only a new process shows: the console script's start-up, a
terminal, a killed process).

``run_cli`` behaves like the subprocess for what the tests look at: the exit status of
``gotrack_cv.app.cli.main`` (argparse's SystemExit included), its stdout and stderr as text (stderr
also holds what C libraries such as FFmpeg write to file descriptor 2, stdout what they write to 1),
stderr and stdout are not terminals (no progress bars), warnings start from a fresh interpreter's
filters, and ``env`` / ``cwd`` apply for the call only.
"""
import contextlib
import io
import os
import runpy
import subprocess
import sys
import tempfile
import warnings
from dataclasses import dataclass

CLI = "import sys; from gotrack_cv.app.cli import main; sys.exit(main())"


@dataclass
class CliResult:
    """What ``subprocess.run(..., capture_output=True, text=True)`` gives, for an in-process run."""
    args: list
    returncode: int
    stdout: str
    stderr: str


@contextlib.contextmanager
def _fd_captured(fd: int):
    """Send file descriptor ``fd`` to a temporary file for the block; yields a list that holds its
    text afterwards."""
    text = []
    with tempfile.TemporaryFile() as tmp:
        saved = os.dup(fd)
        os.dup2(tmp.fileno(), fd)
        try:
            yield text
        finally:
            os.dup2(saved, fd)
            os.close(saved)
            tmp.seek(0)
            text.append(tmp.read().decode("utf-8", "replace"))


@contextlib.contextmanager
def _environment(env, cwd):
    saved_env, saved_cwd, saved_tmp = dict(os.environ), os.getcwd(), tempfile.tempdir
    tempfile.tempdir = None                         # gettempdir() reads TMPDIR again, as a new process would
    if env is not None:
        os.environ.clear()
        os.environ.update({str(k): str(v) for k, v in env.items()})
    if cwd is not None:
        os.chdir(cwd)
    try:
        yield
    finally:
        os.chdir(saved_cwd)
        os.environ.clear()
        os.environ.update(saved_env)
        tempfile.tempdir = saved_tmp


def _fresh_warning_filters():
    """The filters of a new interpreter (python -W default would show more)."""
    warnings.resetwarnings()
    for cat in (DeprecationWarning, PendingDeprecationWarning, ImportWarning, ResourceWarning):
        warnings.simplefilter("ignore", cat)


def _in_process(call, args, env, cwd) -> CliResult:
    """Run ``call()`` (returns an exit status) as a command would run: output captured, SystemExit
    turned into the status, the environment, cwd and warning state restored afterwards."""
    out, err = io.StringIO(), io.StringIO()
    showwarning = warnings.showwarning
    with _environment(env, cwd), warnings.catch_warnings(), _fd_captured(1) as c_out, _fd_captured(2) as c_err:
        _fresh_warning_filters()
        try:
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                try:
                    code = call()
                except SystemExit as exc:          # argparse: usage errors (2), --help (0); sys.exit
                    code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
                    if isinstance(exc.code, str):
                        print(exc.code, file=sys.stderr)
        finally:
            warnings.showwarning = showwarning
            sys.stdout.flush()
            sys.stderr.flush()
    return CliResult(args, int(code or 0), out.getvalue() + c_out[0], err.getvalue() + c_err[0])


def run_cli(*argv, cwd=None, env=None, timeout=None) -> CliResult:
    """``gotrack-cv ARGV...`` in this process; ``timeout`` is accepted for the subprocess's signature
    and not enforced."""
    from gotrack_cv.app.cli import main

    args = [str(a) for a in argv]
    return _in_process(lambda: main(args), ["gotrack-cv", *args], env, cwd)


def run_script(path, *argv, cwd=None, env=None) -> CliResult:
    """``python PATH ARGV...`` in this process (``sys.argv`` and ``sys.path[0]`` as the interpreter
    sets them for a script)."""
    path, args = str(path), [str(a) for a in argv]

    def call():
        saved_argv, saved_path = sys.argv, list(sys.path)
        sys.argv = [path, *args]
        sys.path.insert(0, os.path.dirname(os.path.abspath(path)))
        try:
            runpy.run_path(path, run_name="__main__")
        finally:
            sys.argv, sys.path[:] = saved_argv, saved_path
        return 0

    return _in_process(call, [path, *args], env, cwd)


def run_cli_process(*argv, cwd=None, env=None, timeout=120):
    """``gotrack-cv ARGV...`` in a fresh interpreter (the console script's code path); returns the
    CompletedProcess (text output)."""
    return subprocess.run([sys.executable, "-c", CLI, *map(str, argv)], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd, env=env)


def write_user_files(folder, n_frames: int, scale: float = 0.5, seed: int = 1):
    """The files a user brings to the commands, in ``folder``: ``box.obj`` (the textured box, mm),
    ``camera.json`` (the RBOT camera scaled by ``scale``) and ``pose.json`` (frame 0's true pose);
    returns (model, camera, frames) of an ``n_frames`` generated sequence."""
    import json

    from gotrack_cv.data import meshes, synthetic

    model = meshes.textured_box(seed=0)
    camera = synthetic.rbot_camera().scaled(scale)
    frames = list(synthetic.make_sequence(model, camera, n_frames, seed=seed))
    model.save(os.path.join(folder, "box.obj"))
    with open(os.path.join(folder, "camera.json"), "w") as f:
        json.dump(camera.to_dict(), f)
    with open(os.path.join(folder, "pose.json"), "w") as f:
        json.dump({"pose": frames[0].pose.tolist()}, f)
    return model, camera, frames
