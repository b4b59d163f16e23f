"""One condition of an experiment: a gait, a constant command and the parameters it changes."""
from dataclasses import dataclass

# Sensor noise of every run (pybullet_sim parameters), drawn from the run's seed: about a
# 14-bit encoder, a differentiated encoder velocity and a MEMS gyro's white noise.
NOISE = {"encoder_noise_rad": 1e-4, "encoder_velocity_noise_rad_s": 0.01, "gyro_noise_rad_s": 0.002}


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

    def overrides(self, seed: int) -> dict:
        o = {"pybullet_sim": dict(NOISE, seed=int(seed)), "com_planner": {"scheme": self.scheme},
             "grf_controller": {"eco": bool(self.eco)}, "gait_scheduler": {}}
        if self.walk_duty is not None:
            o["com_planner"]["walk_duty"] = o["gait_scheduler"]["walk_duty"] = float(self.walk_duty)
        return o
