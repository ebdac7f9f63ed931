<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile for a vehicle on a network of its own (and for every process of
  orchestrator -processes host). Export it on each vehicle's computer:

    export FASTRTPS_DEFAULT_PROFILES_FILE=<this file>   # Fast DDS 2.x (Jazzy)
    export FASTDDS_DEFAULT_PROFILES_FILE=<this file>    # Fast DDS 3.x

  UDPv4 only, with non_blocking_send: a UDP send that would block (its socket buffer full,
  as it is within half a second once the link is cut and packets wait for an ARP reply that
  never comes) is dropped instead. Without it, every publish of the vehicle blocks until the
  link is back, its own control loop included: a rehearsed 1 s link cut froze a vehicle's
  process for the whole cut, and it fell (docs/operation.md). Shared memory is left out so
  that, on one machine, the network namespaces' "hosts" talk only through the network.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>avo_ismc_udp</transport_id>
        <type>UDPv4</type>
        <non_blocking_send>true</non_blocking_send>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="avo_ismc_vehicle" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>avo_ismc_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
