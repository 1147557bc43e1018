<?xml version="1.0" encoding="UTF-8"?>
<add>
    <tlLogic id="0" type="static" programID="own" offset="0">
        <phase duration="5" state="rrrrrrrrrrrr"/>
        <phase duration="40" state="rrrGGgrrrGGg"/>
        <phase duration="3" state="rrryyyrrryyy"/>
        <phase duration="2" state="rrrrrrrrrrrr"/>
        <phase duration="5" state="rrrrrrrrrrrr"/>
        <phase duration="12" state="GGgrrrGGgrrr"/>
        <phase duration="3" state="yyyrrryyyrrr"/>
        <phase duration="2" state="rrrrrrrrrrrr"/>
    </tlLogic>
</add>

