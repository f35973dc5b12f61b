"""The DDS side of the ROS 2 bridge: a domain confined to the loopback interface, ROS 2's QoS
profiles, and endpoints that carry ROS 2's names and type hash.

Cyclone DDS by default discovers its peers by multicast on every network interface. CogRun
never lets it: :func:`loopback_config` is the configuration every participant here is made with
(the ``lo`` interface, no multicast, the one unicast peer 127.0.0.1) unless a user hands their
robot's own (:func:`participant`, ``config=``: their interface and peers). The profiles are
ROS 2's: the default one (reliable, keep last 10, volatile) for commands, the sensor-data one
(best effort, keep last 5) for scans (:data:`DEFAULT`, :data:`SENSOR_DATA`). An endpoint made by
:func:`writer` or :func:`reader` is on the topic as ROS 2 spells it (``rt/…``), with the type's
ROS 2 name and, in its USER_DATA, the type hash ROS 2 (Iron and later) reads.

Examples:
    >>> "127.0.0.1" in loopback_config() and "<AllowMulticast>false" in loopback_config()
    True
"""

from __future__ import annotations

from typing import Any

from cogrun.envs.ros2.messages import dds_topic, idl_type, type_hash

__all__ = ["DEFAULT", "SENSOR_DATA", "loopback_config", "missing_extra", "participant", "qos",
           "reader", "writer"]

#: ROS 2's QoS profiles: (reliable, depth)
DEFAULT = ("reliable", 10)
SENSOR_DATA = ("best_effort", 5)


def missing_extra() -> str | None:
    """What to install for the bridge, in one line, when the ``ros2`` extra's packages are not
    there; ``None`` when they are."""
    import importlib.util

    lacking = [m for m in ("cyclonedds", "rosbags") if importlib.util.find_spec(m) is None]
    if not lacking:
        return None
    return (f"CogRun's ROS 2 bridge needs the ros2 extra ({', '.join(lacking)} missing): "
            f"pip install 'cogrun[ros2]'")


def loopback_config() -> str:
    """A Cyclone DDS configuration that keeps every sample on this machine: the ``lo``
    interface, no multicast, unicast discovery of 127.0.0.1 only."""
    return ("<CycloneDDS><Domain><General>"
            '<Interfaces><NetworkInterface name="lo"/></Interfaces>'
            "<AllowMulticast>false</AllowMulticast>"
            "</General><Discovery>"
            '<Peers><Peer address="127.0.0.1"/></Peers>'
            "<ParticipantIndex>auto</ParticipantIndex>"
            "</Discovery></Domain></CycloneDDS>")


_DOMAINS: dict[int, tuple[Any, str]] = {}  # a process configures each domain once


def participant(domain_id: int = 0, config: str | None = None) -> tuple[Any, Any]:
    """``(domain, participant)`` on ``domain_id``, configured by ``config`` (default:
    :func:`loopback_config`). Keep the domain alive as long as the participant. Cyclone DDS
    configures a domain once in a process: a second participant on it shares it, and asking
    for another configuration of it is refused."""
    lacking = missing_extra()
    if lacking:
        raise ImportError(lacking)
    from cyclonedds.domain import Domain, DomainParticipant

    config = config or loopback_config()
    known = _DOMAINS.get(domain_id)
    if known is None:
        known = _DOMAINS[domain_id] = (Domain(domain_id, config), config)
    elif known[1] != config:
        raise ValueError(f"DDS domain {domain_id} is already configured otherwise in this "
                         f"process; one configuration a domain")
    return known[0], DomainParticipant(domain_id)


def qos(profile: tuple[str, int], msgtype: str | None = None) -> Any:
    """The ``cyclonedds`` QoS of a ROS 2 profile, with ``msgtype``'s type hash in USER_DATA."""
    from cyclonedds.core import Policy, Qos
    from cyclonedds.util import duration

    kind, depth = profile
    reliability = Policy.Reliability.Reliable(duration(milliseconds=100)) \
        if kind == "reliable" else Policy.Reliability.BestEffort
    policies = [reliability, Policy.History.KeepLast(depth), Policy.Durability.Volatile]
    if msgtype is not None:
        policies.append(Policy.Userdata(f"typehash={type_hash(msgtype)};".encode()))
    return Qos(*policies)


def _topic(dp: Any, name: str, msgtype: str) -> Any:
    from cyclonedds.topic import Topic

    return Topic(dp, dds_topic(name), idl_type(msgtype))


def writer(dp: Any, name: str, msgtype: str, profile: tuple[str, int] = DEFAULT) -> Any:
    """A ``DataWriter`` of ``msgtype`` on the ROS 2 topic ``name`` (``/cmd_vel``)."""
    from cyclonedds.pub import DataWriter

    return DataWriter(dp, _topic(dp, name, msgtype), qos(profile, msgtype))


def reader(dp: Any, name: str, msgtype: str, profile: tuple[str, int] = DEFAULT) -> Any:
    """A ``DataReader`` of ``msgtype`` on the ROS 2 topic ``name``."""
    from cyclonedds.sub import DataReader

    return DataReader(dp, _topic(dp, name, msgtype), qos(profile, msgtype))
