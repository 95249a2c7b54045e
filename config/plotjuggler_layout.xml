<?xml version='1.0' encoding='UTF-8'?>
<!-- PlotJuggler layout for uav_prognosis (File > Load layout; ROS 2 topic subscriber or a bag):
     SoC estimate, FE with its 5-95 % bounds, RMT, and the events as dots (each event's t_s
     [s since the first estimate] at its stamp; the name is in the message). Without a
     namespace; for a vehicle's (namespace:=uav1), `uav-prognosis layouts` writes them (README). -->
<root>
 <tabbed_widget name="Main Window" parent="main_window">
  <Tab containers="1" tab_name="uav_prognosis">
   <Container>
    <DockSplitter orientation="-" sizes="0.3;0.3;0.25;0.15" count="4">
     <DockArea name="SoC">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1.02" bottom="0"/>
       <limitY min="0" max="1"/>
       <curve name="/battery_estimate/percentage" color="#1f77b4"/>
      </plot>
     </DockArea>
     <DockArea name="Flight endurance [s]">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/flight_endurance/data" color="#d62728"/>
       <curve name="/prognosis/primary_prediction/fe_lo_s" color="#ff9896"/>
       <curve name="/prognosis/primary_prediction/fe_hi_s" color="#ff9896"/>
      </plot>
     </DockArea>
     <DockArea name="Remaining mission time [s]">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/remaining_mission_time/data" color="#2ca02c"/>
      </plot>
     </DockArea>
     <DockArea name="Threshold events [s]">
      <plot mode="TimeSeries" style="Dots" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/prognosis_event_msg/t_s" color="#9467bd"/>
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <currentTabIndex index="0"/>
 </tabbed_widget>
 <use_relative_time_offset enabled="1"/>
 <Plugins>
  <plugin ID="ROS2 Topic Subscriber">
   <use_header_stamp value="true"/>
   <discard_large_arrays value="true"/>
   <max_array_size value="100"/>
   <selected_topics>
    <topic name="/battery_estimate"/>
    <topic name="/flight_endurance"/>
    <topic name="/remaining_mission_time"/>
    <topic name="/prognosis/primary_prediction"/>
    <topic name="/prognosis_event_msg"/>
   </selected_topics>
  </plugin>
 </Plugins>
</root>
