"""A module for tests/ros/test_stop_signals.py whose import never ends: it stands for a
compiled module's initialization (a pybind11 one such as scipy's pypocketfft), which turns
a KeyboardInterrupt raised while it runs into ``ImportError: initialization failed``."""

try:
    print("importing", flush=True)  # inside the try: the signal may come from here on
    while True:
        sum(range(1000))
except KeyboardInterrupt as exc:
    raise ImportError("initialization failed") from exc


def main() -> None:
    """Never reached."""
