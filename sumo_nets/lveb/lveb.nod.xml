<?xml version="1.0" encoding="UTF-8"?>
<!-- LVEB: a straight one-way road of 3 lanes (3.2 m), 400 m, AVs drive towards +x. -->
<nodes>
    <node id="A" x="0.0" y="0.0" type="priority"/>
    <node id="B" x="400.0" y="0.0" type="priority"/>
</nodes>
