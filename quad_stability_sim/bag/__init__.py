"""Record and replay rosbag2-compatible MCAP bags (ros2 bag, Foxglove and rosbags read them).

    from quad_stability_sim.bag.recorder import BagRecorderNode, BagWriter
    from quad_stability_sim.bag.reader import BagReader, BagError
    from quad_stability_sim.bag.player import BagPlayer
    from quad_stability_sim.bag.cli import main, recover     # quad-stability-bag

The names are also available from this package (imported on first use).
"""
_EXPORTS = {"BagRecorderNode": "recorder", "BagWriter": "recorder", "BagReader": "reader", "BagError": "reader",
            "BagMessage": "reader", "TopicInfo": "reader", "BagPlayer": "player", "recover": "cli"}


def __getattr__(name):
    if name in _EXPORTS:
        import importlib
        return getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    raise AttributeError(name)
