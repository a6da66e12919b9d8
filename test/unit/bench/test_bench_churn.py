"""flmpc-bench ros --peer-churn: the controller's stall lines, the verdicts, the profile."""

from pathlib import Path
import xml.etree.ElementTree as ElementTree

from flmpc_ros.bench import churn
from flmpc_ros.bench.ros import build_parser
import pytest

NS = {'p': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}


def test_the_stall_lines_of_the_controller_log_are_read_back():
    # the line controller_node._publish logs, as rclpy's logger writes it
    log = ('[INFO] [1766600000.1] [controller]: parameters updated: ts\n'
           '[WARN] [1766600001.2] [controller]: /command/torque publish blocked the loop for '
           '0.333 s (in the middleware)\n'
           '[WARN] [1766600002.3] [controller]: /diagnostics publish blocked the loop for '
           '0.012 s (in the middleware)\n')
    assert churn.logged_stalls(log) == [('/command/torque', 0.333), ('/diagnostics', 0.012)]
    assert churn.logged_stalls('') == []


def _figures(block, gap, ts=0.002):
    return {'ts_s': ts, 'worst_publish_block_s': block, 'worst_torque_gap_received_s': gap}


@pytest.mark.parametrize('block, gap, met', [
    (None, 0.004, (True, True)),     # no block logged (none > Ts), gap exactly 2 Ts
    (0.0021, 0.0039, (False, True)),
    (None, 0.0041, (True, False)),
    (None, None, (True, False)),     # no torque received: nothing proves the gap
])
def test_the_targets_are_a_block_of_at_most_ts_and_a_gap_of_at_most_2_ts(block, gap, met):
    verdicts = churn.verdicts(_figures(block, gap))
    assert tuple(verdicts.values()) == met


def test_the_report_says_where_shared_memory_is_and_the_verdicts():
    figures = {**_figures(None, 0.003), 'rate_hz': 500.0, 'duration_s': 600.0,
               'fastdds_profile': '/x/config/fastdds_loopback_udp.xml',
               'subscribers_started': 170, 'kills': {'SIGKILL': 85, 'SIGINT': 85},
               'load_average_1min': {'start': 1.0, 'mean': 1.5, 'max': 2.0},
               'shared_memory_mapped': {'sim_node': False, 'controller': False,
                                        'churn subscriber': True},
               'publish_blocks_over_ts': 0, 'publish_blocks_over_100ms': 0,
               'publish_blocks_by_topic': {}, 'torques_received': 300000,
               'torque_gap_received_ms': {'p50': 2.0, 'p99': 2.5, 'max': 3.0},
               'torque_gaps_received_over_2ts': 0, 'worst_torque_gap_published_s': 0.0029,
               'worst_state_gap_published_s': 0.0031, 'worst_torque_gap_delivered_s': 0.0042}
    text = churn.format_churn([figures])
    assert 'as the middleware delivered it 4.2 ms' in text
    assert 'fastdds_loopback_udp.xml' in text
    assert 'shared memory mapped in: churn subscriber' in text
    assert 'worst none > Ts' in text
    assert text.count(': met') == 2


def test_no_profile_tells_the_nodes_to_load_none_and_a_profile_leaves_localhost():
    assert churn.profile_environment(None) == {churn.PROFILE_VARIABLE: 'none'}
    environment = churn.profile_environment(churn.default_profile())
    # under LOCALHOST rmw_fastrtps would set its own transports over the profile's
    assert environment['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SYSTEM_DEFAULT'
    assert Path(environment['FASTRTPS_DEFAULT_PROFILES_FILE']).is_file()


def test_the_shipped_profile_is_udp_on_the_loopback_only_without_shared_memory():
    root = ElementTree.parse(churn.default_profile()).getroot()
    [descriptor] = root.findall('p:transport_descriptors/p:transport_descriptor', NS)
    assert descriptor.findtext('p:type', namespaces=NS) == 'UDPv4'
    assert [a.text for a in descriptor.findall('p:interfaceWhiteList/p:address', NS)] == \
        ['127.0.0.1']
    [participant] = root.findall('p:participant', NS)
    assert participant.get('is_default_profile') == 'true'
    rtps = participant.find('p:rtps', NS)
    # no built-in transports: shared memory is one of them
    assert rtps.findtext('p:useBuiltinTransports', namespaces=NS) == 'false'
    assert [t.text for t in rtps.findall('p:userTransports/p:transport_id', NS)] == \
        [descriptor.findtext('p:transport_id', namespaces=NS)]
    for where in ('metatrafficUnicastLocatorList', 'initialPeersList'):
        addresses = rtps.findall(f'p:builtin/p:{where}/p:locator/p:udpv4/p:address', NS)
        assert [a.text for a in addresses] == ['127.0.0.1'], where
    assert rtps.find('p:builtin/p:metatrafficMulticastLocatorList', NS) is None


def test_peer_churn_defaults_to_100_and_500_hz():
    args = build_parser().parse_args(['--peer-churn'])
    assert args.peer_churn and args.rates is None and args.fastdds_profile == ''
    assert churn.CHURN_RATES_HZ == (100.0, 500.0)


def _loops(*loops):
    return {'loops': {f'loop{i}': {'torque_rate_hz': 100.0 * fraction,
                                   'rate_fraction': fraction, 'fifo_threads': threads,
                                   'scheduler_log': [], 'sigint_exit_s': stop}
                      for i, (fraction, threads, stop) in enumerate(loops, 1)},
            'fifo_priority': 50, 'ts_s': 0.01, 'duration_s': 30.0, 'cores': 2,
            'probe_wait_lateness_ms': {'p99': 1.0, 'max': 5.0},
            'load_average_1min': {'start': 1.0, 'mean': 2.0, 'max': 3.0}}


def test_each_fifo_loop_keeps_95_percent_of_its_rate_and_stops_within_5_s():
    from flmpc_ros.bench import fifo_loops
    report = _loops((0.99, 1, 1.2), (0.95, 0, 4.9), (0.949, 0, 5.1))
    verdicts = fifo_loops.verdicts(report)
    rate = ' torque >= 95 % of 1 / ts'
    assert verdicts['loop1' + rate] and verdicts['loop2' + rate] and not verdicts['loop3' + rate]
    assert verdicts['loop2 SIGINT exit <= 5 s'] and not verdicts['loop3 SIGINT exit <= 5 s']
    text = fifo_loops.format_fifo_loops(report)
    assert 'loop1: torque 99.0 Hz (99.0 % of 1 / ts), FIFO threads 1' in text
    assert text.count('MISSED') == 2
