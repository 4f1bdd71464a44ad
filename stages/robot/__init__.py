"""The arm both testbeds and the analyses share: the Barrett WAM's DH table, joint limits and
kinematics (a real WAM's logs are analysed with the same model), and the URDF text the
testbeds load. No simulator import."""
