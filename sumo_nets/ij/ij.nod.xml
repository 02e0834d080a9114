<?xml version="1.0" encoding="UTF-8"?>
<!-- IJ: a four-arm priority intersection C at the origin. Main road W-C-E (2 lanes each way, 3.2 m, priority),
     cross road N-C-S (1 lane each way), sidewalks everywhere. Marked crossings on the N and S arms; on the E arm an
     unmarked crossing (priority="false") that pedestrians jaywalk across. AVs drive W -> E. -->
<nodes>
    <node id="C" x="0.0" y="0.0" type="priority"/>
    <node id="W" x="-200.0" y="0.0" type="priority"/>
    <node id="E" x="200.0" y="0.0" type="priority"/>
    <node id="N" x="0.0" y="150.0" type="priority"/>
    <node id="S" x="0.0" y="-150.0" type="priority"/>
</nodes>
