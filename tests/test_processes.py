"""empc.processes: a Ctrl-C in a terminal (SIGINT to the whole process group) while workers run ends the
run in its starting process only: no worker traceback, no hang, no worker left."""

import os
import signal
import subprocess
import sys
import textwrap
import time

SCRIPT = textwrap.dedent("""
    import time
    from empc.processes import spawn_pool

    def work(x):
        time.sleep(30)
        return x

    if __name__ == "__main__":
        try:
            with spawn_pool(2) as pool:
                result = pool.map_async(work, range(4))
                print("ready", flush=True)
                result.get(60)
        except KeyboardInterrupt:
            print("interrupted", flush=True)
            raise SystemExit(130)
""")


def test_ctrl_c_to_the_process_group_ends_the_run_cleanly(tmp_path):
    script = tmp_path / "pool.py"
    script.write_text(SCRIPT)
    run = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           start_new_session=True, cwd=tmp_path)
    try:
        assert run.stdout.readline().strip() == "ready"
        time.sleep(1.0)                                  # the workers are in their tasks
        os.killpg(run.pid, signal.SIGINT)                # what a terminal's Ctrl-C does
        out, err = run.communicate(timeout=20)
    finally:
        if run.poll() is None:
            os.killpg(run.pid, signal.SIGKILL)
    assert run.returncode == 130 and out.strip() == "interrupted"
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert _group_empties(run.pid, within=10.0), "a worker outlived the run"


def _group_empties(pgid, within) -> bool:
    """The process group has no member left (the workers, once init has reaped them) within the time."""
    deadline = time.monotonic() + within
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.1)
    return False
