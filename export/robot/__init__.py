"""What runs on the robot, numpy only (Python >= 3.8, numpy >= 1.17): copy this folder's files into the ROS
package's src/ folder (README "On the robot"). runtime (model file + forward pass), features and clustering
(context features), geometry (the model's frame), mixture (the mixture head's Gaussians), online (the streaming predictor), ros_messages (ROS
conversions). They import each other as `export.robot.<name>` here and as lone files on the robot."""
