//! Retargeting: glove angles to hand joints, tracker poses to arm joints.
