<?xml version='1.0' encoding='UTF-8'?>
<root>
 <tabbed_widget name="Main Window" parent="main_window">
  <Tab tab_name="bladevib" containers="1">
   <Container>
    <DockSplitter orientation="-" sizes="0.25;0.25;0.25;0.25" count="4">
     <DockArea name="displacement (mm)">
      <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
       <range right="1" left="0" bottom="0" top="1"/>
       <limitY/>
       <curve name="/plot/displacement/P1_dx_mm/position" color="#e6194b"/>
       <curve name="/plot/displacement/P2_dx_mm/position" color="#3cb44b"/>
       <curve name="/plot/displacement/P3_dx_mm/position" color="#4363d8"/>
       <curve name="/plot/displacement/P4_dx_mm/position" color="#f58231"/>
       <curve name="/plot/displacement/P5_dx_mm/position" color="#911eb4"/>
      </plot>
     </DockArea>
     <DockArea name="confidence">
      <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
       <range right="1" left="0" bottom="0" top="1"/>
       <limitY/>
       <curve name="/plot/confidence/P1/position" color="#e6194b"/>
       <curve name="/plot/confidence/P2/position" color="#3cb44b"/>
       <curve name="/plot/confidence/P3/position" color="#4363d8"/>
       <curve name="/plot/confidence/P4/position" color="#f58231"/>
       <curve name="/plot/confidence/P5/position" color="#911eb4"/>
       <curve name="/plot/confidence/F1/position" color="#e6194b"/>
       <curve name="/plot/confidence/F2/position" color="#3cb44b"/>
      </plot>
     </DockArea>
     <DockArea name="drift (px)">
      <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
       <range right="1" left="0" bottom="0" top="1"/>
       <limitY/>
       <curve name="/drift/vector/x" color="#e6194b"/>
       <curve name="/drift/vector/y" color="#3cb44b"/>
      </plot>
     </DockArea>
     <DockArea name="modes (Hz)">
      <plot style="Lines" mode="TimeSeries" flip_x="false" flip_y="false">
       <range right="1" left="0" bottom="0" top="1"/>
       <limitY/>
       <curve name="/plot/modes/mode1_frequency_hz/position" color="#e6194b"/>
       <curve name="/plot/modes/mode2_frequency_hz/position" color="#3cb44b"/>
       <curve name="/plot/modes/mode3_frequency_hz/position" color="#4363d8"/>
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
    <topic name="/plot/displacement"/>
    <topic name="/plot/confidence"/>
    <topic name="/plot/modes"/>
    <topic name="/drift"/>
    <topic name="/diagnostics"/>
   </selected_topics>
  </plugin>
 </Plugins>
 <previouslyLoaded_Datafiles/>
 <customMathEquations/>
 <snippets/>
</root>
