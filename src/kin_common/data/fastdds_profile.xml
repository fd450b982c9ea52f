<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS participant profile for Kin's node processes: announce more often while
     starting, so a graph of freshly started processes is matched in well under a second
     instead of waiting for the 3 s periodic announcement when an early one is missed. -->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <participant profile_name="kin_participant" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <initialAnnouncements>
              <count>20</count>
              <period><sec>0</sec><nanosec>50000000</nanosec></period>
            </initialAnnouncements>
            <leaseAnnouncement><sec>1</sec><nanosec>0</nanosec></leaseAnnouncement>
            <leaseDuration><sec>10</sec><nanosec>0</nanosec></leaseDuration>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
