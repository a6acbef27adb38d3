<?xml version='1.0' encoding='UTF-8'?>
<root>
 <tabbed_widget name="Main Window" parent="main_window">
  <Tab tab_name="Errors and torques (Figs. 4, 6–7)" containers="1">
   <Container>
    <DockSplitter orientation="-" count="4" sizes="0.250000;0.250000;0.250000;0.250000">
     <DockArea name="Fig. 4 (a, b): tip errors er1, er2 (m, measured)">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/msr/controller/er[0]" color="#1f77b4"/>
       <curve name="/msr/controller/er[1]" color="#ff7f0e"/>
      </plot>
     </DockArea>
     <DockArea name="Fig. 4 (c): mass error em = xmd − xm (m, measured)">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/msr/controller/em" color="#2ca02c"/>
      </plot>
     </DockArea>
     <DockArea name="Figs. 6–7: base motor torque τ1, computed vs applied (N·m)">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/msr/controller/tau_computed[0]" color="#1f77b4"/>
       <curve name="/msr/controller/tau_applied[0]" color="#d62728"/>
      </plot>
     </DockArea>
     <DockArea name="Figs. 6–7: second-link motor torque τ2, computed vs applied (N·m)">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/msr/controller/tau_computed[1]" color="#ff7f0e"/>
       <curve name="/msr/controller/tau_applied[1]" color="#d62728"/>
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <Tab tab_name="Contact and θ̂dk (Figs. 8–9)" containers="1">
   <Container>
    <DockSplitter orientation="-" count="3" sizes="0.333333;0.333333;0.333333">
     <DockArea name="Fig. 8 (a): desired xrd1, true tip xr1 and mass xm (m)">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/msr/controller/xrd1" color="#5a5a5a"/>
       <curve name="/msr/plant/xr[0]" color="#1f77b4"/>
       <curve name="/msr/plant/xm" color="#2ca02c"/>
      </plot>
     </DockArea>
     <DockArea name="Fig. 8 (b): contact force on the mass (N)">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/msr/plant/contact_force" color="#d62728"/>
      </plot>
     </DockArea>
     <DockArea name="Fig. 9: estimate θ̂dk of θdk = ks/KI, and its true value">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/msr/controller/theta_dk" color="#9467bd"/>
       <curve name="/msr/plant/theta_dk" color="#5a5a5a"/>
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <Tab tab_name="θ̂r estimates (Figs. 10–12)" containers="1">
   <Container>
    <DockSplitter orientation="-" count="3" sizes="0.333333;0.333333;0.333333">
     <DockArea name="Fig. 10: θ̂r estimates, KI-type parameters">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/msr/controller/theta_r[9]" color="#1f77b4"/>
       <curve name="/msr/controller/theta_r[3]" color="#ff7f0e"/>
       <curve name="/msr/controller/theta_r[0]" color="#2ca02c"/>
       <curve name="/msr/controller/theta_r[6]" color="#9467bd"/>
      </plot>
     </DockArea>
     <DockArea name="Fig. 11: θ̂r estimates, ks-type parameters">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/msr/controller/theta_r[4]" color="#1f77b4"/>
       <curve name="/msr/controller/theta_r[1]" color="#ff7f0e"/>
       <curve name="/msr/controller/theta_r[7]" color="#2ca02c"/>
      </plot>
     </DockArea>
     <DockArea name="Fig. 12: θ̂r estimates, masses">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/msr/controller/theta_r[5]" color="#1f77b4"/>
       <curve name="/msr/controller/theta_r[2]" color="#ff7f0e"/>
       <curve name="/msr/controller/theta_r[8]" color="#2ca02c"/>
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <Tab tab_name="Controller" containers="1">
   <Container>
    <DockSplitter orientation="-" count="3" sizes="0.333333;0.333333;0.333333">
     <DockArea name="Controller status (0 starting, 1 running, 2 finished, 3–10 safe stops) and measured contact">
      <plot mode="TimeSeries" style="Steps" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/msr/controller/status" color="#d62728"/>
       <curve name="/msr/controller/contact" color="#1f77b4"/>
      </plot>
     </DockArea>
     <DockArea name="Controller: overruns counted so far">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/msr/controller/overruns" color="#d62728"/>
      </plot>
     </DockArea>
     <DockArea name="Controller timing: wake lateness and compute time (ns)">
      <plot mode="TimeSeries" style="Lines" flip_x="false" flip_y="false">
       <range left="0" right="1" top="1" bottom="0"/>
       <limitY/>
       <curve name="/msr/controller/wake_lateness_ns" color="#1f77b4"/>
       <curve name="/msr/controller/compute_ns" color="#ff7f0e"/>
      </plot>
     </DockArea>
    </DockSplitter>
   </Container>
  </Tab>
  <currentTabIndex index="0"/>
 </tabbed_widget>
 <use_relative_time_offset enabled="1"/>
 <Plugins/>
 <customMathEquations/>
 <snippets/>
</root>
