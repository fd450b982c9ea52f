"""Where a sample in a sensorimotor database came from (the `origin` field of sample clouds)."""

OWN = 0  # the robot's own babbling
TRANSFERRED = 1  # mapped from another robot's database
CORRESPONDENCE = 2  # collected while pairing the two robots for transfer

NAMES = {OWN: "own", TRANSFERRED: "transferred", CORRESPONDENCE: "correspondence"}
BY_NAME = {v: k for k, v in NAMES.items()}
