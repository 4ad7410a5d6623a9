from wavedrive.common.signals import Command
from wavedrive.common.wire import Mode
from wavedrive.vehicle.modes import ModeMachine

MS = 1_000_000


def test_arms_only_with_a_two_way_fresh_link_and_stops_on_timeout():
    m = ModeMachine(link_timeout_s=0.5, brake_force=-1000.0)
    assert m.mode == Mode.DISARMED
    assert m.update(0, None, None) == []
    assert m.update(1, 10 * MS, None, two_way=False) == []  # heard, but it has not heard us
    tr = m.update(2, 10 * MS, None, two_way=True)
    assert [t.new for t in tr] == [Mode.ARMED] and m.armed
    assert m.gate(Command(500.0, 0.1)) == Command(500.0, 0.1)
    tr = m.update(3, 600 * MS, None)
    assert [t.new for t in tr] == [Mode.STOPPED] and "link timeout" in tr[0].reason
    assert m.gate(Command(500.0, 0.1)) == Command(-1000.0, 0.0)
    # latched: a fresh link alone does not re-arm
    assert m.update(4, 10 * MS, None) == [] and m.mode == Mode.STOPPED
    tr = m.request(5, Mode.ARMED, "button", 10 * MS, None)
    assert [t.new for t in tr] == [Mode.ARMED]


def test_estop_and_fault():
    m = ModeMachine(0.5, -1.0)
    m.update(0, 0, None)
    assert m.armed
    assert [t.new for t in m.request(1, Mode.STOPPED, "key", 0, None)] == [Mode.STOPPED]
    assert m.request(2, Mode.ARMED, "", 10 * MS, "serial lost") == []  # cannot arm a faulted car
    tr = m.update(3, 0, "serial lost")
    assert tr[0].new == Mode.FAULT and "serial lost" in tr[0].reason
    assert m.request(4, Mode.ARMED, "", None, None) == []  # no link: no arming
