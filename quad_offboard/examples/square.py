"""Take off, fly a 2 m square at 2.5 m, land.

    quad-sitl --lockstep &                       # or any PX4 / ArduPilot vehicle
    python -m quad_offboard.examples.square --lockstep
"""

from quad_offboard.api import connect
from quad_offboard.examples._cli import fly, parse


async def main(url: str, autopilot: str = "auto", lockstep: bool = False, log: str | None = None,
               config: str | None = None) -> None:
    async with connect(url, controller="recommended", output="rates", autopilot=autopilot,
                       lockstep=lockstep, log_dir=log, config=config) as vehicle:
        print("-- taking off")
        await vehicle.takeoff(2.5)
        for x, y, yaw in ((2.0, 0.0, 90.0), (2.0, 2.0, 180.0), (0.0, 2.0, 270.0), (0.0, 0.0, 0.0)):
            print(f"-- going to north {x} m, east {y} m, heading {yaw} deg", flush=True)
            await vehicle.goto(x, y, -2.5, yaw_deg=yaw, speed=1.0)
        print("-- landing")
        result = await vehicle.land()
        print(f"-- {result.message}")


if __name__ == "__main__":
    args = parse(__doc__)
    fly(main(args.connect, args.autopilot, args.lockstep, args.log, args.config))
