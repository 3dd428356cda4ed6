//! Networks on tch (libtorch): the convolutional autoencoder (CAE) that summarises a workspace in
//! 16 numbers, and the DDPG actor-critic learner core. Nothing here touches the network.
