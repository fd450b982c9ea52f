"""QoS profiles, chosen per kind of topic (contract.md: commands and samples reliable,
snapshots reliable + transient local so late joiners get the last one)."""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# Lockstep command/response traffic: nothing may be dropped, the queue only needs to absorb
# a burst (an evaluator sends one command per test goal back to back).
COMMAND = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=200,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)
# Streams of new samples (each message a batch of rows): reliable, deep enough that a slow
# recorder does not lose rows, shallow enough that the writer's history stays small.
SAMPLES = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=100,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)
# Latched snapshots (database, transferred batch): the last one is kept for late joiners.
LATCHED = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
# Evaluations and requests: reliable, modest depth.
EVENTS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=50,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)
# A run's results (evaluations): reliable and kept for a reader that matches late. A run of
# few samples can finish before the orchestrator's reader and the evaluator's writer have
# matched each other (discovery is not symmetric in time); a volatile evaluation was then
# lost and the run failed. Volatile readers (monitors, tests) still match a writer of this.
RESULTS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1000,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
