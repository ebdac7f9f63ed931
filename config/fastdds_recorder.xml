<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile of the orchestrator's recorder on one machine (the orchestrator sets it for
  its own process only, and only where no profile is set already). The nodes' processes start
  after the recorder and take a second or two to come up (imports, the compiled kernel); the
  recorder's participant announces itself 5 times in its first 0.5 s by default, then every
  3 s, and until its next announcement it did not see the last nodes' endpoints: the run
  waited about 2 s for the graph (measured: matched 3.9 s after the start, 2.3 s with this
  profile). Announcing every 0.1 s for 3 s covers the nodes' start-up.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="avo_ismc_recorder" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <initialAnnouncements>
              <count>30</count>
              <period><nanosec>100000000</nanosec></period>
            </initialAnnouncements>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
