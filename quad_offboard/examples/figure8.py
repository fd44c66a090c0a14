"""Take off, fly one figure-8 (2 m by 1 m, 12 s) about where the vehicle holds, then hold.

    quad-sitl --lockstep &
    python -m quad_offboard.examples.figure8 --lockstep
"""

from quad_offboard.api import Figure8Reference, connect
from quad_offboard.examples._cli import fly, parse


async def main(url: str, autopilot: str = "auto", lockstep: bool = False, log: str | None = None,
               config: str | None = None) -> None:
    async with connect(url, autopilot=autopilot, lockstep=lockstep, log_dir=log, config=config,
                       on_exit="hold") as vehicle:
        print("-- taking off")
        await vehicle.takeoff(2.5)
        print("-- following a figure-8")
        await vehicle.follow(Figure8Reference(amplitude_x_m=1.0, amplitude_y_m=0.5, period_s=12.0))
        print("-- holding")
        await vehicle.hold()
        async for s in vehicle.controller_state():
            print(f"-- error at hold: {max(abs(e) for e in s.e[:3]) * 1e3:.1f} mm (supervisor {s.supervisor})")
            break
    # leaving the block hands the vehicle to the autopilot's own hold (on_exit="hold")


if __name__ == "__main__":
    args = parse(__doc__)
    fly(main(args.connect, args.autopilot, args.lockstep, args.log, args.config))
