<?xml version="1.0" encoding="UTF-8"?>
<!-- Vehicle and pedestrian types shared by every scenario. -->
<additional>
    <!-- AVs: moved by the environment's bicycle model (moveToXY); dimensions and limits match the env's. -->
    <vType id="av" vClass="passenger" length="4.5" width="1.8" minGap="2.5" accel="5.0" decel="5.0"
           emergencyDecel="9.0" maxSpeed="20.0" sigma="0" color="1,0,0"/>
    <!-- background vehicles: Krauss, driven by SUMO -->
    <vType id="bv" vClass="passenger" length="4.5" width="1.8" minGap="2.5" accel="2.6" decel="4.5"
           emergencyDecel="9.0" maxSpeed="20.0" sigma="0.5" color="0.2,0.4,1"/>
    <!-- cars on a roadside parking strip (a lane only vClass custom1 may use) -->
    <vType id="parked" vClass="custom1" length="4.5" width="1.8" minGap="0.5" accel="3.0" decel="6.0"
           emergencyDecel="9.0" maxSpeed="15.0" sigma="0" color="0.5,0.5,0.5"/>
    <!-- pedestrians that ignore vehicle foes (jaywalkers / intruders) -->
    <vType id="ped" vClass="pedestrian" length="0.3" width="0.5" minGap="0.2" maxSpeed="3.0"
           jmIgnoreFoeProb="1" jmIgnoreFoeSpeed="100" color="1,0.8,0"/>
</additional>
