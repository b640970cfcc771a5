"""The tests start the virtual bench exactly as the demo does: `mavcal sim` as a separate process on free
ports, known only by its command line and the lines it prints (see mavcal.service.simproc)."""

from mavcal.service.simproc import Bench, free_udp_port, run_bench

__all__ = ["Bench", "free_udp_port", "run_bench"]
