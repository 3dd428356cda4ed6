# The learner: exactly one. It samples from the replay server and serves the weights.
apiVersion: v1
kind: Service
metadata:
  name: hwr-learner
  labels:
    app.kubernetes.io/name: hwr-learner
    app.kubernetes.io/component: learner
spec:
  selector:
    app.kubernetes.io/name: hwr-learner
  ports:
    - name: grpc
      port: 50052
      targetPort: grpc
---
# The learner's checkpoints (nets, targets, optimisers, step, rng), so a new pod resumes.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: hwr-learner-checkpoints
  labels:
    app.kubernetes.io/name: hwr-learner
    app.kubernetes.io/component: learner
spec:
  accessModes: ["ReadWriteOnce"]
  resources:
    requests:
      storage: 5Gi
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: hwr-learner
  labels:
    app.kubernetes.io/name: hwr-learner
    app.kubernetes.io/component: learner
spec:
  replicas: 1
  # Never two learners at once: the old pod goes before the new one starts (and the volume is
  # ReadWriteOnce).
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/name: hwr-learner
  template:
    metadata:
      labels:
        app.kubernetes.io/name: hwr-learner
        app.kubernetes.io/component: learner
    spec:
      terminationGracePeriodSeconds: 60
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
      containers:
        - name: learner
          image: hwr
          imagePullPolicy: IfNotPresent
          env:
            - name: HWR_CONFIG
              valueFrom:
                configMapKeyRef:
                  name: hwr-run
                  key: config
            - name: OMP_NUM_THREADS
              value: "2"
          args:
            - learner
            - --listen=0.0.0.0:50052
            - --health-listen=0.0.0.0:8081
            - --replay=https://hwr-replay-server:50051
            - --config=/config/$(HWR_CONFIG)
            - --checkpoint-dir=/data/checkpoints
            # A restarted pod continues from the newest complete checkpoint on its volume.
            - --resume
            - --token-file=/secrets/token/token
            - --tls-cert=/secrets/tls/tls.crt
            - --tls-key=/secrets/tls/tls.key
            - --tls-ca=/secrets/tls/ca.crt
          ports:
            - name: grpc
              containerPort: 50052
            - name: health
              containerPort: 8081
          startupProbe:
            grpc:
              port: 8081
            periodSeconds: 2
            failureThreshold: 150
          readinessProbe:
            grpc:
              port: 8081
            periodSeconds: 5
          livenessProbe:
            grpc:
              port: 8081
            periodSeconds: 10
            failureThreshold: 6
          resources:
            requests:
              cpu: "2"
              memory: 2Gi
            limits:
              memory: 4Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: checkpoints
              mountPath: /data/checkpoints
            - name: config
              mountPath: /config
              readOnly: true
            - name: token
              mountPath: /secrets/token
              readOnly: true
            - name: tls
              mountPath: /secrets/tls
              readOnly: true
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: checkpoints
          persistentVolumeClaim:
            claimName: hwr-learner-checkpoints
        - name: config
          configMap:
            name: hwr-configs
        - name: token
          secret:
            secretName: hwr-token
        - name: tls
          secret:
            secretName: hwr-tls
        - name: tmp
          emptyDir: {}
