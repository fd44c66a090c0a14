"""Follow a target that moves on a circle and is seen once a second (a perception script's output):
each new sighting replans the reference smoothly from where it is; then land.

    quad-sitl --lockstep &
    python -m quad_offboard.examples.moving_target --lockstep
"""

import math

from quad_offboard.api import connect
from quad_offboard.examples._cli import fly, parse


def target_at(t: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Where the target is at *t* and how fast it moves: a 1.5 m circle at 2.5 m, one lap in 30 s."""
    w = 2 * math.pi / 30.0
    pos = (1.5 * math.sin(w * t), 1.5 - 1.5 * math.cos(w * t), -2.5)
    vel = (1.5 * w * math.cos(w * t), 1.5 * w * math.sin(w * t), 0.0)
    return pos, vel


async def main(url: str, autopilot: str = "auto", lockstep: bool = False, log: str | None = None,
               config: str | None = None, sightings: int = 12) -> None:
    async with connect(url, autopilot=autopilot, lockstep=lockstep, log_dir=log, config=config) as vehicle:
        print("-- taking off")
        await vehicle.takeoff(2.5)
        t0 = vehicle.flight_time
        for _ in range(sightings):  # one sighting a second
            pos, vel = target_at(vehicle.flight_time - t0)
            vehicle.set_target(*pos, velocity=vel)
            print(f"-- target seen at north {pos[0]:.2f} m, east {pos[1]:.2f} m")
            await vehicle.sleep(1.0)
        await vehicle.hold()
        print("-- landing")
        await vehicle.land()


if __name__ == "__main__":
    args = parse(__doc__)
    fly(main(args.connect, args.autopilot, args.lockstep, args.log, args.config))
