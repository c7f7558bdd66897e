"""Imported by a fork server in tests/test_zygote.py: it leaves a thread running there."""

import threading
import time

threading.Thread(target=time.sleep, args=(3600,), name="left running", daemon=True).start()
