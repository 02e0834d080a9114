<?xml version="1.0" encoding="UTF-8"?>
<!-- RPC: a straight one-way road, 300 m, AVs drive towards +x: lane 0 a roadside parking strip (2.5 m, vClass
     custom1 only, so SUMO never routes traffic onto it), lanes 1-2 driving lanes (3.2 m). -->
<nodes>
    <node id="A" x="0.0" y="0.0" type="priority"/>
    <node id="B" x="300.0" y="0.0" type="priority"/>
</nodes>
