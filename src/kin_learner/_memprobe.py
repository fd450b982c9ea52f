"""The learner's database and store without ROS, for the soak test's reference: babble `n`
samples against analytic kinematics and print 'samples rss_bytes' every `every` samples."""

import sys
import tempfile
from pathlib import Path

from kin_common.memory import node_allocator_settings, resident_bytes
from kin_learner.babbling import GoalBabbler
from kin_learner.models import make_model
from kin_learner.store import SampleStore
from kin_sim.arm import load_arm


def main(arm_path: str, n: int, every: int) -> None:
    node_allocator_settings()  # the allocator settings of a node process (kin_common.runner.run_node)
    arm = load_arm(arm_path)
    model = make_model("wnn", arm.dof, arm.limits)
    babbler = GoalBabbler.for_arm(model, arm, seed=0, sigma=0.2, sigma_delta_ratio=1.0)
    with tempfile.TemporaryDirectory() as d, SampleStore(Path(d) / "s.db", run="probe", robot="arm") as store:
        for i in range(n):
            q = babbler.next_command()
            added = model.database.own_count
            store.append(babbler.observe(q, arm.fk(q)), q, arm.fk(q), 0, added)
            if (i + 1) % every == 0:
                print(i + 1, resident_bytes(), flush=True)


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]))
