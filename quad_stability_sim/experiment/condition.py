"""One condition of an experiment: a gait, a constant command and the parameters it changes."""
from dataclasses import dataclass, field

# Sensor noise of every run (pybullet_sim parameters), drawn from the run's seed: about a
# 14-bit encoder, a differentiated encoder velocity and a MEMS gyro's white noise.
NOISE = {"encoder_noise_rad": 1e-4, "encoder_velocity_noise_rad_s": 0.01, "gyro_noise_rad_s": 0.002}
# The base's start pose, offset per seed (pybullet_sim parameters, drawn from the seed): a few
# mm and mrad, as a robot put down by hand, so that seeds are runs that really differ. Seed k
# of the baseline and of the treatment start alike and hear the same noise: a paired design.
INITIAL_POSE_SPREAD = {"initial_position_offset_m": 0.005, "initial_attitude_offset_rad": 0.005}


@dataclass
class Condition:
    name: str
    gait: str
    vx: float
    vy: float = 0.0
    wz: float = 0.0
    scheme: str = "synchronous"
    eco: bool = True
    walk_duty: float | None = None  # None: the params file's
    role: str = ""  # "baseline" / "treatment" in a comparison
    params: dict = field(default_factory=dict)  # more parameters it sets, {node: {name: value}} (a sweep's)

    def overrides(self, seed: int) -> dict:
        o = {"pybullet_sim": dict(NOISE, **INITIAL_POSE_SPREAD, seed=int(seed)),
             "com_planner": {"scheme": self.scheme}, "grf_controller": {"eco": bool(self.eco)}, "gait_scheduler": {}}
        if self.walk_duty is not None:
            o["com_planner"]["walk_duty"] = o["gait_scheduler"]["walk_duty"] = float(self.walk_duty)
        for node, values in self.params.items():
            o.setdefault(node, {}).update(values)
        return o
