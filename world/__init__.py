"""The simulated world: layouts (`scenario`), the PyBullet core (`core`) and its Zenoh process (`process`)."""
