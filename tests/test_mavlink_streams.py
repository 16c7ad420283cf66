"""Stream-rate negotiation: the SET_MESSAGE_INTERVAL ladder, driven with explicit acks and times."""

from agvfmu.mavlink.link import mavlink
from agvfmu.mavlink.streams import StreamRateNegotiator

VEHICLE = (1, 1)
LOCAL_POSITION_NED, ATTITUDE = 32, 30  # MAVLink message ids
ACCEPTED, DENIED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED


def request(messages):
    """(message id, rate Hz, confirmation) of the one SET_MESSAGE_INTERVAL in ``messages``."""
    (msg,) = messages
    assert msg.get_type() == "COMMAND_LONG" and msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
    assert (msg.target_system, msg.target_component) == VEHICLE
    return int(msg.param1), round(1e6 / msg.param2, 6), msg.confirmation


def test_denied_rates_fall_down_the_ladder_stream_by_stream():
    streams = StreamRateNegotiator(50.0)
    assert request(streams.poll(0.0, VEHICLE)) == (LOCAL_POSITION_NED, 50.0, 0)
    assert streams.poll(0.5, VEHICLE) == []  # waiting for the answer
    streams.on_ack(DENIED, 0.0)
    assert request(streams.poll(0.6, VEHICLE)) == (LOCAL_POSITION_NED, 40.0, 0)  # at once
    streams.on_ack(ACCEPTED, 0.0)
    assert streams.accepted_rate == 40.0
    assert request(streams.poll(0.7, VEHICLE)) == (ATTITUDE, 50.0, 0)  # its own ladder
    streams.on_ack(DENIED, 0.0)
    assert request(streams.poll(0.8, VEHICLE)) == (ATTITUDE, 40.0, 0)
    streams.on_ack(DENIED, 0.0)
    assert request(streams.poll(0.9, VEHICLE)) == (ATTITUDE, 25.0, 0)
    streams.on_ack(ACCEPTED, 0.0)
    assert streams.accepted_rate == 25.0  # the lowest of the accepted rates
    assert not streams.pending and streams.poll(5.0, VEHICLE) == []


def test_the_ladder_starts_at_the_wanted_rate():
    streams = StreamRateNegotiator(30.0)
    assert request(streams.poll(0.0, VEHICLE))[1] == 30.0
    streams.on_ack(DENIED, 0.0)
    assert request(streams.poll(0.0, VEHICLE))[1] == 25.0  # 50 and 40 are above what was wanted


def test_an_unanswered_request_is_repeated_each_second_five_times_then_given_up():
    streams = StreamRateNegotiator(25.0)
    sent = []
    for k in range(150):
        sent += [request([m]) for m in streams.poll(0.1 * k, VEHICLE)]
    assert sent[:5] == [(LOCAL_POSITION_NED, 25.0, c) for c in range(5)]  # confirmation counts up
    assert sent[5:10] == [(ATTITUDE, 25.0, c) for c in range(5)]
    assert len(sent) == 10 and not streams.pending and streams.accepted_rate is None


def test_a_stream_no_rate_is_accepted_for_is_given_up_and_late_acks_are_ignored():
    streams = StreamRateNegotiator(2.0)
    for rate in (2.0, 1.0):
        assert request(streams.poll(0.0, VEHICLE)) == (LOCAL_POSITION_NED, rate, 0)
        streams.on_ack(DENIED, 0.0)
    assert request(streams.poll(0.0, VEHICLE)) == (ATTITUDE, 2.0, 0)
    streams.on_ack(ACCEPTED, 0.0)
    streams.on_ack(ACCEPTED, 0.0)  # nothing in flight: ignored
    assert streams.accepted_rate == 2.0 and not streams.pending


def test_the_accepted_rate_is_the_lowest_even_when_a_later_stream_gets_more():
    streams = StreamRateNegotiator(40.0)
    request(streams.poll(0.0, VEHICLE))
    streams.on_ack(DENIED, 0.0)
    assert request(streams.poll(0.0, VEHICLE)) == (LOCAL_POSITION_NED, 25.0, 0)
    streams.on_ack(ACCEPTED, 0.0)
    assert request(streams.poll(0.0, VEHICLE)) == (ATTITUDE, 40.0, 0)
    streams.on_ack(ACCEPTED, 0.0)
    assert streams.accepted_rate == 25.0  # poses come at the slower stream's rate
