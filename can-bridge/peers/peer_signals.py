"""Signal handling shared by the drive peers: SIGTERM and SIGINT ask a peer to stop, SIGUSR1 to
fault its first node."""
import signal


def install_flags():
    """Installs the handlers and returns the flags they set, {"stop": bool, "fault": bool}.

    The handlers only set flags. A handler runs in the main thread between two bytecodes; one that
    took a lock (threading.Event.set does) could interrupt the main thread holding that very lock
    in Event.wait, and the peer would never exit (seen once in CI)."""
    flags = {"stop": False, "fault": False}

    def on_signal(signum, _frame):
        flags["fault" if signum == signal.SIGUSR1 else "stop"] = True

    for signum in (signal.SIGTERM, signal.SIGINT, signal.SIGUSR1):
        signal.signal(signum, on_signal)
    return flags
