"""The wire protocol: message types, key expressions and Zenoh sessions. Knows nothing of PyBullet."""
