"""The writer process's entry point: ``python -m crane_hil.recording.writer_main``.

It empties the pipe from its first millisecond. The encoding needs numpy, orjson and the MCAP
writer, whose imports take 150-220 ms here; a simulated run fills the 1 MiB pipe in about 100 ms
of that, and its loop then waited on the full pipe for 35-70 ms of every run. So this module
imports only the standard library, starts a
:class:`~crane_hil.recording.pipe_reader.PipeReader` on the pipe (the process's stdin),
and only then imports :mod:`crane_hil.recording.writer_process`, whose :func:`serve` takes its
frames from the reader.

Durability is the pipe's: what the reader holds is the process's, as what the pipe held was, and
is written whatever happens to the loop's process. The reader stops reading while it holds
:data:`~crane_hil.recording.pipe_reader.MAX_HELD_BYTES`, so a writer that falls behind still
holds the loop back, as the pipe did.
"""

from __future__ import annotations

import contextlib
import os
import signal

from crane_hil.recording.pipe_reader import PipeReader


def plain_scheduling() -> None:
    """Ordinary scheduling on every CPU, whatever the parent had (it may run SCHED_FIFO, pinned).
    Linux applies both to the calling thread and to the threads it starts later: called first."""
    with contextlib.suppress(AttributeError, OSError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    with contextlib.suppress(AttributeError, OSError):
        os.sched_setaffinity(0, range(os.cpu_count() or 1))


def main() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the loop's: it closes the recorder
    plain_scheduling()
    reader = PipeReader(0).start()
    from crane_hil.recording import writer_process  # the encoding's imports, while the pipe drains

    code = writer_process.serve(reader)
    # the file is finished (or abandoned) and the status line written when serve() returns:
    # nothing is left to flush, and the interpreter's teardown (numpy, orjson, the MCAP writer)
    # took 30-35 ms here, which Recorder.close() waits for at the end of every run
    os._exit(code)


if __name__ == "__main__":
    main()
