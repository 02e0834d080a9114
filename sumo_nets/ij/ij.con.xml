<?xml version="1.0" encoding="UTF-8"?>
<connections>
    <crossing node="C" edges="NC CN" priority="true" width="3.0"/>
    <crossing node="C" edges="SC CS" priority="true" width="3.0"/>
    <crossing node="C" edges="CE EC" priority="false" width="3.0"/>
</connections>
