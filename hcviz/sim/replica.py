"""A replica of the office floor of the paper's Section V (Karaoğuz et al., KTH).

Office1, Office2, a meeting room, a kitchen and the corridor that links them. 15 tabletops: ten
desks (five per office), a storage table in Office2 that nobody uses, the meeting table, the
kitchen counter and two kitchen tables; a safebox in the meeting room whose flat top is at table
height (the paper's one false tabletop); 17 chairs around the used tables; ten people with desks,
recurring meetings and kitchen breaks; six waypoints (one per room, two in the corridor).

Layout (metres, x east, y north)::

    y=13 +-----------+-----------+---------+
         |  Office1  |  Office2  | Kitchen |
    y=7  +---d-------+-----d-----+----d----+
         |              Corridor           |
    y=5  +------d----+-------------------------+  (x 0..22)
         |  Meeting  |
    y=0  +-----------+
        x=0         x=7/8       x=16      x=22
"""

from __future__ import annotations

import math

from hcviz.sim.world import (
    Chair,
    Door,
    Meeting,
    Person,
    Room,
    Surface,
    Table,
    Waypoint,
    World,
    rect,
    walls_from_rooms,
)
from hcviz.sim.worldformat import world_from_dict, world_to_dict

NORTH, SOUTH, EAST, WEST = math.pi / 2, -math.pi / 2, 0.0, math.pi


def replica_world() -> World:
    """The paper's office (deterministic; validated through the world-file reader)."""
    rooms = [
        Room("Office1", "office", rect(0.0, 7.0, 8.0, 13.0)),
        Room("Office2", "office", rect(8.0, 7.0, 16.0, 13.0)),
        Room("Kitchen", "kitchen", rect(16.0, 7.0, 22.0, 13.0)),
        Room("Corridor", "corridor", rect(0.0, 5.0, 22.0, 7.0)),
        Room("Meeting", "meeting", rect(0.0, 0.0, 7.0, 5.0)),
    ]
    doors = [Door(3.5, 7.0, 1.0), Door(12.0, 7.0, 1.0), Door(19.0, 7.0, 1.0), Door(5.7, 5.0, 1.0)]

    tables: list[Table] = []
    chairs: list[Chair] = []

    def desk(
        tid: str,
        room: str,
        poly: list[tuple[float, float]],
        chair_xy_yaw: tuple[float, float, float],
        height: float = 0.72,
    ) -> None:
        tables.append(Table(tid, room, "desk", poly, height))
        x, y, yaw = chair_xy_yaw
        chairs.append(Chair(f"chair{len(chairs) + 1:02d}", tid, x, y, yaw))

    # Office1: three desks on the north wall, two on the east wall.
    desk("o1_desk1", "Office1", rect(0.4, 12.1, 1.8, 12.8), (1.1, 11.65, NORTH))
    desk("o1_desk2", "Office1", rect(2.4, 12.1, 3.8, 12.8), (3.1, 11.65, NORTH))
    desk("o1_desk3", "Office1", rect(4.4, 12.1, 5.8, 12.8), (5.1, 11.65, NORTH))
    desk("o1_desk4", "Office1", rect(7.1, 10.3, 7.8, 11.7), (6.65, 11.0, EAST))
    desk("o1_desk5", "Office1", rect(7.1, 8.2, 7.8, 9.6), (6.65, 8.9, EAST), height=0.74)
    # Office2: three on the north wall, two on the east wall, the storage table on the west wall.
    desk("o2_desk1", "Office2", rect(8.4, 12.1, 9.8, 12.8), (9.1, 11.65, NORTH))
    desk("o2_desk2", "Office2", rect(10.4, 12.1, 11.8, 12.8), (11.1, 11.65, NORTH))
    desk("o2_desk3", "Office2", rect(12.4, 12.1, 13.8, 12.8), (13.1, 11.65, NORTH), height=0.75)
    desk("o2_desk4", "Office2", rect(15.1, 10.3, 15.8, 11.7), (14.65, 11.0, EAST))
    desk("o2_desk5", "Office2", rect(15.1, 8.2, 15.8, 9.6), (14.65, 8.9, EAST))
    tables.append(Table("o2_storage", "Office2", "storage", rect(8.2, 7.6, 8.9, 9.2), 0.8, used=False))
    # Meeting room: one table, four chairs.
    tables.append(Table("meeting_table", "Meeting", "meeting", rect(2.0, 1.8, 4.6, 3.0), 0.74))
    for x, y, yaw in ((2.7, 1.35, NORTH), (3.9, 1.35, NORTH), (2.7, 3.45, SOUTH), (3.9, 3.45, SOUTH)):
        chairs.append(Chair(f"chair{len(chairs) + 1:02d}", "meeting_table", x, y, yaw))
    # Kitchen: counter on the north wall (no chairs), two tables with three chairs.
    tables.append(Table("kitchen_counter", "Kitchen", "counter", rect(16.5, 12.2, 20.5, 12.8), 0.9))
    tables.append(Table("kitchen_table1", "Kitchen", "kitchen_table", rect(17.0, 8.8, 18.2, 10.0), 0.75))
    tables.append(Table("kitchen_table2", "Kitchen", "kitchen_table", rect(19.8, 8.8, 20.8, 9.8), 0.75))
    for tid, x, y, yaw in (
        ("kitchen_table1", 17.6, 8.35, NORTH),
        ("kitchen_table1", 17.6, 10.45, SOUTH),
        ("kitchen_table2", 20.3, 8.35, NORTH),
    ):
        chairs.append(Chair(f"chair{len(chairs) + 1:02d}", tid, x, y, yaw))

    surfaces = [
        Surface("safebox", "Meeting", "safebox", rect(6.1, 0.2, 6.8, 0.8), 0.8),
        Surface("o2_cabinet", "Office2", "cabinet", rect(13.6, 7.2, 14.9, 7.6), 1.4),
    ]

    arrive = [8.0, 8.25, 8.5, 9.0, 8.75, 8.1, 9.25, 8.4, 8.6, 9.0]
    leave = [16.5, 17.0, 17.25, 18.0, 17.5, 16.75, 18.25, 17.0, 17.75, 17.5]
    lunch = [11.75, 12.0, 12.0, 12.25, 11.5, 12.0, 12.5, 11.75, 12.25, 12.0]
    people = []
    desks = [t for t in tables if t.kind == "desk"]
    for i, (t, a, lv, lu) in enumerate(zip(desks, arrive, leave, lunch)):
        chair = next(c.id for c in chairs if c.table == t.id)
        breaks = [(10.0 + 0.25 * (i % 4), 0.2), (lu, 0.5)]
        if i % 3 != 2:
            breaks.append((14.75 + 0.25 * (i % 3), 0.2))
        people.append(
            Person(
                f"p{i + 1:02d}", t.id, chair, a, lv, breaks, [0, 1, 2, 3, 4] if i != 6 else [0, 1, 2, 3], 0.08
            )
        )
    meetings = [
        Meeting("standup", "meeting_table", [0, 1, 2, 3, 4], 9.5, 0.25, ["p01", "p02", "p06", "p07"]),
        Meeting("office1_weekly", "meeting_table", [0], 10.5, 1.0, ["p01", "p03", "p04", "p05"]),
        Meeting("office2_weekly", "meeting_table", [2], 14.0, 1.0, ["p06", "p08", "p09", "p10"]),
        Meeting("project", "meeting_table", [1, 3], 13.5, 1.5, ["p02", "p04", "p08", "p09"]),
        Meeting("review", "meeting_table", [4], 11.0, 0.75, ["p03", "p05", "p07", "p10"]),
    ]
    waypoints = [
        Waypoint("WayPoint1", "Office1", 3.6, 9.6),
        Waypoint("WayPoint2", "Office2", 11.8, 9.6),
        Waypoint("WayPoint3", "Kitchen", 19.0, 11.0),
        Waypoint("WayPoint4", "Meeting", 5.3, 3.6),
        Waypoint("WayPoint5", "Corridor", 5.0, 6.0),
        Waypoint("WayPoint6", "Corridor", 15.0, 6.0),
    ]
    world = World(
        name="replica",
        rooms=rooms,
        walls=walls_from_rooms(rooms, doors),
        tables=tables,
        surfaces=surfaces,
        chairs=chairs,
        people=people,
        waypoints=waypoints,
        seed=0,
        doors=doors,
        meetings=meetings,
        patrol_sweeps_per_day=24,
    )
    return world_from_dict(world_to_dict(world), source="replica")
