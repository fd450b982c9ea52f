"""A process that ignores SIGINT (used by tests of NodeProcess.stop's escalation)."""

import os
import signal
import time

signal.signal(signal.SIGINT, signal.SIG_IGN)
open(os.environ["KIN_READY_FILE"], "w").close()
while True:
    time.sleep(1)
